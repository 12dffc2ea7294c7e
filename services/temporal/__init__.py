"""Temporal integration (paper section 3.6): best trajectories through the trellis of pose candidates.

Modules: :mod:`services.temporal.list_viterbi` (the N best trajectories, Eq. 9). See docs/temporal.md.
"""
