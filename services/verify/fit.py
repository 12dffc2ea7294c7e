"""Fitting verification on training data: the gammas (maximum likelihood) and the clustering threshold
(cross-validation).

The samples come from :mod:`services.pipeline.fitting` (which reads the training sequences); the
functions here are pure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import PART_GROUPS
from services.verify.gamma import fit_gamma
from services.verify.likelihood import Likelihoods

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

DEFAULT_MARGINS: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0)


@dataclass
class TrainingSamples:
    """Distances of true poses on training frames, per camera.

    Attributes
    ----------
    shape : list of float
        ``D_c`` of the true pose, one per camera and person-frame.
    parts : dict of str to list of float
        Per part group.
    texture : list of float
        ``D_t`` per camera of the true pose under a texture acquired from an earlier frame.
    """

    shape: list[float] = field(default_factory=list)
    parts: dict[str, list[float]] = field(default_factory=lambda: {g: [] for g in PART_GROUPS})
    texture: list[float] = field(default_factory=list)


@dataclass(frozen=True, eq=False)
class ClusterRecord:
    """One training person-frame's exhaustive verification, for choosing the clustering threshold.

    Attributes
    ----------
    group : str
        What cross-validation folds are made of (the sequence).
    log_likelihood : (N,) float array
        Of every hypothesis, in priority order.
    error_cm : (N,) float array
        ``d_x`` of each to the truth.
    labels : (N,) int array
        Cluster of each (:func:`services.verify.leader_clusters`).
    leaders : (L,) int array
    """

    group: str
    log_likelihood: FloatArray
    error_cm: FloatArray
    labels: IntArray
    leaders: IntArray


def _positive(values: list[float], what: str) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size < 2:
        raise ValueError(f"not enough {what} samples to fit ({a.size}); give more training frames")
    return np.maximum(a, 1e-3)


def fit_likelihoods(
    samples: TrainingSamples, provenance: dict[str, Any], expand_margin: float | None = None
) -> Likelihoods:
    """Maximum-likelihood gammas of the samples (texture only when there are texture samples)."""
    texture = fit_gamma(_positive(samples.texture, "texture")) if len(samples.texture) >= 2 else None
    return Likelihoods(
        shape=fit_gamma(_positive(samples.shape, "shape")),
        parts={g: fit_gamma(_positive(samples.parts[g], f"{g} shape")) for g in PART_GROUPS},
        texture=texture,
        expand_margin=expand_margin,
        provenance=provenance,
    )


def clustered_outcome(record: ClusterRecord, margin: float | None) -> tuple[int, int]:
    """``(top-1 index, evaluations)`` of clustered verification at ``margin`` (None: exhaustive)."""
    ll = record.log_likelihood
    n = ll.shape[0]
    if n == 0:
        return -1, 0
    if margin is None:
        evaluated = np.ones(n, dtype=bool)
    else:
        lead = ll[record.leaders]
        best = lead.max()
        passed = np.flatnonzero(lead >= best - margin) if np.isfinite(best) else np.arange(len(lead))
        evaluated = np.isin(record.labels, passed)
        evaluated[record.leaders] = True
    idx = np.flatnonzero(evaluated)
    top = int(idx[np.lexsort((idx, -ll[idx]))[0]])
    return top, int(evaluated.sum())


def margin_figures(records: list[ClusterRecord], margin: float | None) -> dict[str, float]:
    """Mean top-1 error (cm), agreement with exhaustive verification, and evaluations per person-frame."""
    errs, same, evals, total = [], [], [], []
    for r in records:
        if r.log_likelihood.size == 0:
            continue
        top, n = clustered_outcome(r, margin)
        full, _ = clustered_outcome(r, None)
        errs.append(r.error_cm[top])
        same.append(top == full)
        evals.append(n)
        total.append(r.log_likelihood.size)
    if not errs:
        raise ValueError("no person-frame with hypotheses to cross-validate on")
    return {
        "top1_error_cm": float(np.mean(errs)),
        "agreement": float(np.mean(same)),
        "evaluations": float(np.mean(evals)),
        "hypotheses": float(np.mean(total)),
        "speedup": float(np.sum(total) / max(np.sum(evals), 1)),
    }


def choose_margin(records: list[ClusterRecord], margins: tuple[float, ...], tolerance_cm: float) -> float:
    """The smallest margin whose mean top-1 error is within ``tolerance_cm`` of exhaustive verification."""
    full = margin_figures(records, None)["top1_error_cm"]
    for m in sorted(margins):
        if margin_figures(records, m)["top1_error_cm"] <= full + tolerance_cm:
            return float(m)
    return float(max(margins))


def cross_validate_margin(
    records: list[ClusterRecord],
    margins: tuple[float, ...] = DEFAULT_MARGINS,
    tolerance_cm: float = 0.5,
    folds: int = 5,
) -> dict[str, Any]:
    """Choose the clustering threshold by cross-validation over the records' groups (blocks of frames).

    Each fold's threshold is chosen on the other folds (:func:`choose_margin`) and measured on the
    fold itself; the returned ``margin`` is chosen on all records. Returns the margin, the held-out
    figures (top-1 error with and without clustering, agreement, speed-up) and the per-margin table.
    """
    if not margins or any(m < 0 for m in margins):
        raise ValueError(f"margins must be non-negative, got {margins!r}")
    groups = sorted({r.group for r in records})
    if len(groups) < 2:
        raise ValueError(f"cross-validation needs at least 2 groups of frames, got {len(groups)}")
    k = min(folds, len(groups))
    fold_of = {g: i % k for i, g in enumerate(groups)}
    held: list[dict[str, float]] = []
    for f in range(k):
        train = [r for r in records if fold_of[r.group] != f]
        test = [r for r in records if fold_of[r.group] == f]
        m = choose_margin(train, margins, tolerance_cm)
        fig = margin_figures(test, m)
        fig["margin"] = m
        fig["exhaustive_top1_error_cm"] = margin_figures(test, None)["top1_error_cm"]
        fig["person_frames"] = float(len(test))
        held.append(fig)
    weights = np.array([h["person_frames"] for h in held])

    def avg(key: str) -> float:
        return float(np.average([h[key] for h in held], weights=weights))

    return {
        "margin": choose_margin(records, margins, tolerance_cm),
        "tolerance_cm": tolerance_cm,
        "folds": k,
        "held_out": {
            "top1_error_cm": avg("top1_error_cm"),
            "exhaustive_top1_error_cm": avg("exhaustive_top1_error_cm"),
            "agreement": avg("agreement"),
            "speedup": float(
                sum(h["hypotheses"] * h["person_frames"] for h in held)
                / max(sum(h["evaluations"] * h["person_frames"] for h in held), 1e-9)
            ),
        },
        "per_margin": {str(m): margin_figures(records, m) for m in sorted(margins)},
    }
