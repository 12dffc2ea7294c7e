"""One compute thread per process: parallelism comes from processes (pools, workers), and a threaded
BLAS or OpenMP inside each only oversubscribes the cores (on a busy machine its threads wait for a
core: a 300,000-point 3x3 product took 100 ms instead of 3 ms here).

It also makes results exact across processes: OpenCV's precise distance transform
(``cv2.DIST_MASK_PRECISE``, which verification and matching use) differs by one float32 ulp between
its threaded and single-threaded paths, and its threaded stripes differ from call to call, so the
same frame scored 1e-9 nats apart in two processes."""

from __future__ import annotations

import os

THREAD_VARIABLES: tuple[str, ...] = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    "OPENCV_FOR_THREADS_NUM",
)
"""The environment variables that size the thread pools of BLAS, OpenMP, numba and OpenCV."""


def default_single_threaded() -> None:
    """Set every :data:`THREAD_VARIABLES` to 1 unless already set; takes effect only before numpy (and
    OpenCV) are imported."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
