"""Baselines the paper compares against: the hierarchical partitioned annealed particle filter (:mod:`.papf`)."""
