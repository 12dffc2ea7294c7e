"""Person ids across frames: greedy nearest-neighbour association of per-frame detections."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def associate(
    previous: dict[int, NDArray[np.float64]], detections: NDArray[np.float64], next_id: int, max_step: float
) -> tuple[list[int], int]:
    """Give each detection a track id.

    Pairs (track, detection) are taken in order of increasing distance, each track and detection
    at most once, while the distance is at most ``max_step`` metres; the remaining detections start
    new tracks numbered from ``next_id`` in detection order.

    Parameters
    ----------
    previous : dict of track id -> (3,) float array
        Last known root of each live track.
    detections : (D, 3) float array, metres
    next_id : int
        First unused track id.

    Returns
    -------
    ids : list of int, one per detection
    next_id : int
    """
    det = np.asarray(detections, dtype=np.float64).reshape(-1, 3)
    ids = [-1] * len(det)
    tracks = sorted(previous)
    if tracks and len(det):
        pos = np.stack([previous[t] for t in tracks])
        d = np.linalg.norm(pos[:, None, :] - det[None, :, :], axis=2)
        order = np.argsort(d, axis=None, kind="stable")
        used_t: set[int] = set()
        for flat in order:
            ti, di = divmod(int(flat), len(det))
            if d[ti, di] > max_step:
                break
            if ti in used_t or ids[di] != -1:
                continue
            ids[di] = tracks[ti]
            used_t.add(ti)
    for k in range(len(det)):
        if ids[k] == -1:
            ids[k] = next_id
            next_id += 1
    return ids, next_id


def track_people(frames: Sequence[NDArray[np.float64]], max_step: float) -> list[list[int]]:
    """Track ids for every frame's detections ``(D_t, 3)``; tracks not seen in a frame end."""
    tracker = Tracker(max_step)
    return [tracker.step(f) for f in frames]


class Tracker:
    """Stateful form of :func:`track_people`, for the trajectory worker that goes frame by frame."""

    def __init__(self, max_step: float) -> None:
        if not max_step > 0:
            raise ValueError(f"max_step must be positive, got {max_step!r}")
        self.max_step = max_step
        self.live: dict[int, NDArray[np.float64]] = {}
        self.next_id = 0

    def step(self, detections: NDArray[np.float64]) -> list[int]:
        det = np.asarray(detections, dtype=np.float64).reshape(-1, 3)
        ids, self.next_id = associate(self.live, det, self.next_id, self.max_step)
        self.live = {i: det[k] for k, i in enumerate(ids)}
        return ids
