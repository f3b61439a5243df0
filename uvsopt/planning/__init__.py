"""uvsopt.planning."""
