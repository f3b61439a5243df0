"""uvsopt.control."""
