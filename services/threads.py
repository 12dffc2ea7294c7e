"""One compute thread per process: parallelism comes from processes (pools, workers), and a threaded
BLAS or OpenMP inside each only oversubscribes the cores (on a busy machine its threads wait for a
core: a 300,000-point 3x3 product took 100 ms instead of 3 ms here)."""

from __future__ import annotations

import os

THREAD_VARIABLES: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
"""The environment variables that size the thread pools of BLAS, OpenMP and numba."""


def default_single_threaded() -> None:
    """Set every :data:`THREAD_VARIABLES` to 1 unless already set; takes effect only before numpy is imported."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
