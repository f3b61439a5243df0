"""uvsopt.estimation."""
