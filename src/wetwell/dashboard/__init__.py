"""The operator's dashboard: a read-only browser view of the control service's transition log."""
