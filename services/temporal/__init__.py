"""Temporal integration (paper section 3.6): the motion model, the N best trajectories, predictions.

Modules: :mod:`~services.temporal.motion` (Eq. 10), :mod:`~services.temporal.kalman` (the root's
prediction), :mod:`~services.temporal.predict` (pose predictions within the body's limits),
:mod:`~services.temporal.list_viterbi` (the N best trajectories, Eq. 9), :mod:`~services.temporal.trellis`
(one person's trellis over time), :mod:`~services.temporal.sampling` (predictions from the N best, Eq. 11),
:mod:`~services.temporal.config`. See docs/temporal.md.
"""
