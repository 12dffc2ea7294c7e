"""When and from which pose a body part's texture is adapted (section 3.7).

Per track, the optimal trajectory's last ``history`` poses (the paper's five; with ``settle_frames`` the
``history`` poses ending that many frames back) are candidates. For each part
group (torso and head, left arm, right arm: :data:`services.body.model.PART_GROUPS`) the pose whose part
matches the shape best (the per-part log-likelihood per observation, from the fitted per-part gammas) is
chosen, provided its fit is at least the threshold: the log-likelihood, per observation, of the
``adapt_quantile`` quantile of the true pose's part distance on the training data
(:func:`part_thresholds`; the gammas are what ``posetrellis fit likelihoods`` fits). A frame adapts a part at
most once, so one good pose is not counted again while it stays among the last five. The chosen pose's
texture (:func:`services.texture.acquire.acquire`) updates that part's texels' Kalman filters
(:func:`services.texture.kalman.kalman_step`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaincinv

from services.body.model import PART_GROUPS
from services.verify.gamma import Gamma

FloatArray = NDArray[np.float64]
GROUP_NAMES: tuple[str, ...] = tuple(PART_GROUPS)


@dataclass(frozen=True, eq=False)
class TrackTexture:
    """A track's texture and what adaptation remembers (part of the trajectory checkpoint).

    Attributes
    ----------
    mean : (T, 3) float array
        Each texel's filtered colour (normalised RGB); meaningless where unknown.
    var : (T,) float array
        Each texel's variance; ``inf`` where never seen.
    last_adapted : (G,) int array
        Per part group, the frame its texture was last adapted from (-1: never).
    frames : (H,) int array
        The last ``history`` frames of the track, oldest first.
    part_ll : tuple of (n_k, G) float arrays
        Per such frame, the per-observation part log-likelihood of each trellis node there (in node order).
    thresholds : (H, G) float array
        Per such frame, the adaptation threshold per part group (per observation).
    adaptations : int
        Part adaptations so far.
    """

    mean: FloatArray
    var: FloatArray
    last_adapted: NDArray[np.int64]
    frames: NDArray[np.int64]
    part_ll: tuple[FloatArray, ...]
    thresholds: FloatArray
    adaptations: int = 0

    @classmethod
    def empty(cls, n_texels: int) -> TrackTexture:
        G = len(GROUP_NAMES)
        return cls(
            np.zeros((n_texels, 3)),
            np.full(n_texels, np.inf),
            np.full(G, -1, dtype=np.int64),
            np.zeros(0, dtype=np.int64),
            (),
            np.zeros((0, G)),
        )

    @property
    def known(self) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = np.isfinite(self.var)
        return out

    def remember(self, frame: int, part_ll: ArrayLike, thresholds: ArrayLike, history: int) -> TrackTexture:
        """This state with frame ``frame``'s node part log-likelihoods ``(n, G)`` and thresholds ``(G,)``
        added, keeping the last ``history`` frames."""
        ll = np.asarray(part_ll, dtype=np.float64).reshape(-1, len(GROUP_NAMES))
        thr = np.asarray(thresholds, dtype=np.float64).reshape(1, len(GROUP_NAMES))
        return replace(
            self,
            frames=np.append(self.frames, int(frame))[-history:],
            part_ll=(*self.part_ll, ll)[-history:],
            thresholds=np.concatenate([self.thresholds, thr])[-history:],
        )


def part_thresholds(parts: Mapping[str, Gamma], cameras: int, quantile: float) -> FloatArray:
    """``(G,)`` per-observation adaptation thresholds for a person seen by ``cameras`` observations.

    The log-likelihood of the ``quantile`` quantile of the true pose's summed part distance
    (``Gamma(cameras k, theta)`` of the fitted per-part gamma), divided by ``cameras``; ``inf`` (never
    adapt) without observations.
    """
    if not 0 < quantile < 1:
        raise ValueError(f"quantile must lie in (0, 1), got {quantile!r}")
    if cameras < 1:
        return np.full(len(GROUP_NAMES), np.inf)
    out = np.empty(len(GROUP_NAMES))
    for g, name in enumerate(GROUP_NAMES):
        s = parts[name].summed(int(cameras))
        # the gamma quantile as scipy.stats.gamma.ppf computes it (scipy.stats alone took a second to import)
        d = float(s.theta * gammaincinv(s.k, quantile))
        out[g] = float(s.log_likelihood(d)) / cameras
    return out


def choose_frames(
    best_ll: ArrayLike, thresholds: ArrayLike, frames: ArrayLike, last_adapted: ArrayLike
) -> NDArray[np.int64]:
    """Per part group, the frame to adapt from, or -1.

    Parameters
    ----------
    best_ll : (H, G) float array
        Per-observation part log-likelihood of the optimal trajectory's pose in each of the last ``H``
        frames (``-inf`` where it has none).
    thresholds : (H, G) float array
    frames : (H,) int array
        Those frames, ascending.
    last_adapted : (G,) int array
        The frame each group was last adapted from (-1: never); only later frames are candidates.

    Returns
    -------
    (G,) int array
        The frame of the highest log-likelihood at or above its threshold (ties: the latest), -1 if none.
    """
    ll = np.asarray(best_ll, dtype=np.float64)
    thr = np.asarray(thresholds, dtype=np.float64)
    f = np.asarray(frames, dtype=np.int64)
    last = np.asarray(last_adapted, dtype=np.int64)
    if ll.ndim != 2 or thr.shape != ll.shape or f.shape != (ll.shape[0],) or last.shape != (ll.shape[1],):
        raise ValueError(
            f"need best_ll and thresholds (H, G), frames (H,) and last_adapted (G,), got {ll.shape}, {thr.shape}, "
            f"{f.shape} and {last.shape}"
        )
    out = np.full(ll.shape[1], -1, dtype=np.int64)
    for g in range(ll.shape[1]):
        ok = np.flatnonzero((ll[:, g] >= thr[:, g]) & np.isfinite(ll[:, g]) & (f > last[g]))
        if ok.size:
            # the latest of the best: argmax over the reversed candidates
            k = ok[::-1][int(np.argmax(ll[ok[::-1], g]))]
            out[g] = f[k]
    return out
