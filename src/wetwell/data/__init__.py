"""A utility's SCADA history: ingest, quality report, resampling, episodes."""
