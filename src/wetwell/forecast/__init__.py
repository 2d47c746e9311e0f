"""Probabilistic multi-step forecasts of the wastewater intake (DIGEST §3)."""
