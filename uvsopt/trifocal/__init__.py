"""uvsopt.trifocal."""
