"""uvsopt.viz."""
