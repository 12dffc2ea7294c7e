"""Temporal integration (paper section 3.6): the motion model, trajectory search and predictions."""
