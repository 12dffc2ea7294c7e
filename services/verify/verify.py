"""Multi-view hypothesis verification (paper section 3.5).

:func:`verify` ranks a person's hypotheses (detections and, with the temporal stage, predictions)
by ``log p(O | pi) = log p(D_s) + log p(D_t)`` (Eqs. 2-7; ``p(D_t)`` only with a texture model, and
then for every hypothesis), each over every observation (a hypothesis that leaves a view counts the
capped distance there), with hypothesis clustering: hypotheses are clustered by ``d_x`` (Eq. 8) in
their given order, the prototypes are evaluated, and only clusters whose prototype is within
``expand_margin`` nats of the best prototype are expanded. Only evaluated hypotheses are returned,
best first (ties keep the input order).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import forward_kinematics
from services.verify.cluster import leader_clusters
from services.verify.config import VerifyConfig
from services.verify.likelihood import Likelihoods
from services.verify.measures import GROUPS, Distances, Measurer, TextureModel, ViewObservation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Verified:
    """Verified hypotheses of one person in one frame, best first.

    Attributes
    ----------
    index : (M,) int array
        Position of each in the input list.
    poses : (M, 13) float array, radians
    roots : (M, 3) float array, metres, world frame
    log_likelihood : (M,) float array
        ``log p(D_s) + log p(D_t)`` (natural log).
    shape_distance : (M,) float array, pixels at the matching scale
        ``D_s`` (Eq. 6), summed over ``cameras``.
    cameras : (M,) int array
        Observations that measured each hypothesis (all of them, for every hypothesis).
    view_distances : (M, C) float array
        ``D_c`` per observation (NaN: not measured).
    part_log_likelihood : (M, 3) float array
        Per part group (:data:`GROUPS`), over every observation (the cap where the group has no
        contour pixel).
    texture_distance : (M,) float array
        ``D_t`` (Eq. 7); NaN without a texture model.
    stats : dict
        ``hypotheses`` (input), ``evaluated``, ``prototypes``, ``expanded`` (clusters), ``ms``.
    """

    index: IntArray
    poses: FloatArray
    roots: FloatArray
    log_likelihood: FloatArray
    shape_distance: FloatArray
    cameras: IntArray
    view_distances: FloatArray
    part_log_likelihood: FloatArray
    texture_distance: FloatArray
    stats: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.index.shape[0])


def score(distances: Distances, likelihoods: Likelihoods) -> tuple[FloatArray, FloatArray]:
    """Total and per-part log-likelihoods ``(N,)``, ``(N, 3)`` of measured distances.

    Every hypothesis is scored over the same observations (:meth:`Measurer.measure` measures each in
    every one). The texture term is added where there is one for every hypothesis alike: a texture
    model measured (``distances.texture``), a fitted texture gamma and observations with images; without
    it the likelihood is the shape term alone for every hypothesis, never a zero for some of them.
    """
    total = likelihoods.shape_log_likelihood(distances.shape_sum, distances.shape_count)
    total = total + texture_term(distances, likelihoods)
    parts = np.stack(
        [
            likelihoods.part_log_likelihood(
                g, np.nansum(distances.parts[:, :, k], axis=1), np.isfinite(distances.parts[:, :, k]).sum(axis=1)
            )
            for k, g in enumerate(GROUPS)
        ],
        axis=1,
    )
    return total, parts


def texture_term(distances: Distances, likelihoods: Likelihoods) -> FloatArray:
    """``(N,)`` ``log p(D_t)`` of measured distances, the same for every hypothesis's observations; zeros
    without a texture measured (``distances.texture``), a fitted texture gamma or an observation with an image.

    Raises
    ------
    ValueError
        When the texture was measured in different observations for different hypotheses.
    """
    n = distances.views.shape[0]
    if distances.texture is None or likelihoods.texture is None:
        return np.zeros(n)
    measured = np.isfinite(distances.texture)
    # observations without an image are left out for every hypothesis alike
    if not measured.any():
        return np.zeros(n)
    cameras = measured.any(axis=0)
    if not np.all(measured[:, cameras]):
        raise ValueError("the texture distance must be measured in the same observations for every hypothesis")
    count = np.full(n, int(cameras.sum()))
    return likelihoods.texture_log_likelihood(distances.texture[:, cameras].sum(axis=1), count)


def verify(
    observations: list[ViewObservation],
    poses: FloatArray,
    roots: FloatArray,
    likelihoods: Likelihoods,
    config: VerifyConfig,
    measurer: Measurer,
    texture: TextureModel | None = None,
) -> Verified:
    """Verify hypotheses ``poses (N, 13)`` at ``roots (N, 3)``, given in priority order.

    With ``config.cluster`` and an ``expand_margin``, hypotheses are clustered and only promising
    clusters are evaluated in full; with ``expand_margin`` None every hypothesis is evaluated.
    """
    start = time.perf_counter()
    P = np.asarray(poses, dtype=np.float64).reshape(-1, 13)
    X = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] != X.shape[0]:
        raise ValueError(f"poses and roots must have the same length, got {P.shape[0]} and {X.shape[0]}")
    n = P.shape[0]
    C = len(observations)
    total = np.full(n, -np.inf)
    parts = np.full((n, len(GROUPS)), -np.inf)
    views = np.full((n, C), np.nan)
    tex = np.full(n, np.nan)
    evaluated = np.zeros(n, dtype=bool)

    def evaluate(idx: IntArray) -> None:
        if idx.size == 0:
            return
        d = measurer.measure(observations, P[idx], X[idx], texture)
        t, p = score(d, likelihoods)
        total[idx], parts[idx], views[idx] = t, p, d.views
        if d.texture is not None:
            tex[idx] = np.nansum(d.texture, axis=1)
        evaluated[idx] = True

    n_prototypes = n_expanded = 0
    if n and config.cluster and config.expand_margin is not None:
        labels, leaders = leader_clusters(forward_kinematics(P, X), config.cluster_radius_m)
        evaluate(leaders)
        n_prototypes = len(leaders)
        best = total[leaders].max()
        if np.isfinite(best):
            passed = np.flatnonzero(total[leaders] >= best - config.expand_margin)
        else:
            passed = np.arange(len(leaders))
        n_expanded = len(passed)
        members = np.flatnonzero(np.isin(labels, passed) & ~evaluated)
        evaluate(members)
    else:
        evaluate(np.arange(n))
    idx = np.flatnonzero(evaluated)
    order = idx[np.lexsort((idx, -total[idx]))]
    shape_count = np.isfinite(views[order]).sum(axis=1)
    return Verified(
        index=order.astype(np.int64),
        poses=P[order],
        roots=X[order],
        log_likelihood=total[order],
        shape_distance=np.nansum(views[order], axis=1),
        cameras=shape_count.astype(np.int64),
        view_distances=views[order],
        part_log_likelihood=parts[order],
        texture_distance=tex[order],
        stats={
            "hypotheses": n,
            "evaluated": int(evaluated.sum()),
            "prototypes": n_prototypes,
            "expanded": n_expanded,
            "observations": C,
            "ms": (time.perf_counter() - start) * 1000.0,
        },
    )
