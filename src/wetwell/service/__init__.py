"""The operational stage: OPC UA plant server, control service, transition log, fine-tuning (DIGEST §8)."""
