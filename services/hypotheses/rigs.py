"""What a rig asks of a library: the viewing elevations its cameras see people at.

Exemplars are views from one elevation above the horizon; a camera looks down at a person at an
elevation that depends on its height, the person's torso height and the distance between them. A
library holds exemplar sets for several elevations and each camera uses the nearest set (per person
and frame). :func:`elevations_for_rig` chooses the sets for a rig from its calibration: it samples
torso positions over the area the cameras look at, takes the range of elevations they produce in
the cameras that see them, and spreads sets over that range no more than ``spacing_deg`` apart, so
that no view is more than half the spacing from its set.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig

FloatArray = NDArray[np.float64]


def working_point(rig: Rig) -> FloatArray:
    """The point nearest (least squares) to every camera's optical axis: where the rig looks.

    With one camera (or parallel axes), the point 4 m along the first camera's axis.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig.cameras:
        d = cam.optical_axis
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ cam.center
    if len(rig.cameras) < 2 or abs(np.linalg.det(A)) < 1e-9:
        cam = rig.cameras[0]
        out: FloatArray = cam.center + 4.0 * cam.optical_axis
        return out
    point: FloatArray = np.asarray(np.linalg.solve(A, b), dtype=np.float64)
    return point


def elevation_range(
    rig: Rig, radius_m: float = 2.0, heights_m: tuple[float, float] = (0.9, 1.4), step_m: float = 0.1
) -> tuple[float, float]:
    """Smallest and largest viewing elevation (degrees) of torso positions the rig sees.

    Positions: a disc of ``radius_m`` around the working point's ground projection, at torso
    heights between ``heights_m``; a camera counts for a position it has in front and in its image.
    """
    wp = working_point(rig)
    g = np.arange(-radius_m, radius_m + 1e-9, step_m)
    X, Y = np.meshgrid(g + wp[0], g + wp[1])
    inside = (X - wp[0]) ** 2 + (Y - wp[1]) ** 2 <= radius_m**2
    pts = []
    for z in np.linspace(heights_m[0], heights_m[1], 3):
        pts.append(np.stack([X[inside], Y[inside], np.full(inside.sum(), z)], axis=1))
    P = np.concatenate(pts)
    els = []
    for cam in rig.cameras:
        ok = (cam.depth(P) > 0.3) & cam.in_image(cam.project(P))
        if not ok.any():
            continue
        d = cam.center[None, :] - P[ok]
        els.append(np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))))
    if not els:
        raise ValueError("no camera of the rig sees the area around its working point")
    e = np.concatenate(els)
    return float(e.min()), float(e.max())


def elevations_for_rig(rig: Rig, spacing_deg: float = 15.0, radius_m: float = 2.0) -> tuple[float, ...]:
    """Elevation sets (degrees, increasing) covering the rig's range at most ``spacing_deg`` apart.

    Sets are centred in the range and rounded to half degrees; a range narrower than the spacing
    gets one set at its middle.
    """
    if not spacing_deg > 0:
        raise ValueError(f"spacing_deg must be positive, got {spacing_deg!r}")
    lo, hi = elevation_range(rig, radius_m)
    n = max(1, math.ceil((hi - lo) / spacing_deg))
    width = (hi - lo) / n
    sets = [lo + width * (k + 0.5) for k in range(n)]
    return tuple(float(np.clip(round(2 * s) / 2, -10.0, 80.0)) for s in sets)
