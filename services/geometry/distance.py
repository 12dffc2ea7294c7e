"""The Euclidean distance transform of a pixel set, exact and the same in every process.

OpenCV's precise distance transform (``cv2.DIST_MASK_PRECISE``, Felzenszwalb's algorithm) returns
the float32 square root of the exact squared distance, but with an error of about one float32 ulp
that depends on its code path: threaded or not, and where the image sits in memory. The same edges
then gave distances one ulp apart in two processes (or two calls), and verification scores 1e-9
nats apart, so a job on several workers did not reproduce the job on one. The squared distance is an
integer, and below :data:`EXACT_BELOW_PX` OpenCV's error is far too small to reach the next one, so
rounding the square recovers it exactly; the result is its correctly rounded square root.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

EXACT_BELOW_PX = 1024.0
"""OpenCV's distances below this are off by well under half a squared pixel (measured: 0.14 at 875 px);
images with larger distances are transformed by SciPy's exact transform instead (slower)."""


def distance_transform(features: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Distance (pixels) from every pixel to the nearest ``True`` pixel, ``(H, W)`` float32.

    Equal to ``scipy.ndimage.distance_transform_edt(~features)`` rounded to float32, at OpenCV's
    speed. Without any ``True`` pixel, every distance is the image diagonal.

    Raises
    ------
    ValueError
        If ``features`` is not a 2-D array.
    """
    e = np.asarray(features, dtype=bool)
    if e.ndim != 2:
        raise ValueError(f"features must be a 2-D image, got shape {e.shape}")
    if not e.any():
        return np.full(e.shape, float(np.hypot(*e.shape)), dtype=np.float32)
    approx = cv2.distanceTransform(np.where(e, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if float(approx.max()) >= EXACT_BELOW_PX:
        from scipy.ndimage import distance_transform_edt

        return np.asarray(distance_transform_edt(~e), dtype=np.float32)
    squared = np.rint(np.square(approx, dtype=np.float64))
    out: NDArray[np.float32] = np.sqrt(squared).astype(np.float32)
    return out
