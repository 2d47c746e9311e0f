"""The station learned from its data, and the environment the controller trains in (DIGEST §4, §6)."""
