"""The template tree's thresholds trained on realistic scenes (``posetrellis fit thresholds``).

``library build`` trains each elevation set's per-level thresholds on renders of the body model
(:mod:`services.hypotheses.training`): clean silhouettes with a little synthetic clutter, the exact
model proportions, a root estimate with Gaussian noise. Real views are harder on the true pose's
branch than that, so the thresholds cut it more often than the survival rate they were set for.
Here the same records come from training scenes with ground truth (``synth --preset train``): every
``stride``-th frame is pre-processed as a job pre-processes it (:mod:`services.pipeline.frames`),
each true person is matched to a detection (:func:`services.pipeline.evaluate.match_people`), and
each of the detection's views that single-view matching would use gives one sample
(:func:`services.hypotheses.training.scene_sample`): the canvas of the pre-processing's edges around
the detection's root estimate, and the true pose's exemplar and torso centre on it.

The sequences are split by name into a fitting part and a held-out part (every ``hold_out_every``-th
sequence in name order). Thresholds are the survival quantile of the fitting part's distances
(:func:`services.hypotheses.training.thresholds_from`); the held-out part measures the real traversal
(:func:`services.hypotheses.training.validate`) with the library's thresholds before and after.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses import Library
from services.hypotheses.build import node_parents
from services.hypotheses.candidates import person_views
from services.hypotheses.training import (
    Sample,
    level_distances,
    pose_index,
    scene_sample,
    thresholds_from,
    validate,
)
from services.io.sequence import open_sequence, read_true_poses
from services.pipeline.config import PipelineConfig
from services.pipeline.evaluate import match_people
from services.pipeline.frames import sequence_frames

FloatArray = NDArray[np.float64]
N_BEST = 300


@dataclass
class SceneSamples:
    """Samples of real views, per sequence, and what was seen on the way.

    Attributes
    ----------
    samples : dict of sequence name to list of Sample
        Each sample's canvas says its elevation set.
    frames, true_person_frames, matched_person_frames, views : int
        Frames sampled; true person-frames in them; those matched to a detection; samples made.
    skipped_views : dict of str to int
        Views of matched detections that matching would not use, by reason.
    """

    samples: dict[str, list[Sample]] = field(default_factory=dict)
    frames: int = 0
    true_person_frames: int = 0
    matched_person_frames: int = 0
    views: int = 0
    skipped_views: dict[str, int] = field(default_factory=dict)


def collect_scene_samples(
    path: str | Path,
    library: Library,
    config: PipelineConfig,
    index: Any,
    out: SceneSamples,
    frames: int | None = None,
    stride: int = 3,
    match_radius_m: float = 0.5,
    progress: Callable[[int], None] | None = None,
) -> None:
    """Add one training sequence's samples to ``out``.

    Parameters
    ----------
    path : a sequence folder with ``groundtruth_angles.json``
    library : Library
    config : PipelineConfig
        Its ``preprocess`` and ``hypotheses`` parts make the canvases exactly as a job does.
    index : cKDTree
        :func:`services.hypotheses.training.pose_index` of the library's grid.
    frames : int, optional
        Walk the first ``frames`` frames only.
    stride : int
        Sample every ``stride``-th frame (the others are pre-processed too: the background models need them).
    """
    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    truth = read_true_poses(path)
    if truth is None:
        raise ValueError(f"{path}: no groundtruth_angles.json (the true poses are needed to train thresholds)")
    name = Path(path).name
    mine = out.samples.setdefault(name, [])
    with open_sequence(path) as seq:
        indices = list(seq.indices[:frames] if frames else seq.indices)
        chosen = set(indices[::stride])
        for frame in sequence_frames(seq, config.preprocess, indices, keep=chosen, progress=progress):
            fp = frame.preprocess
            out.frames += 1
            people = truth.people(fp.index)
            pids = sorted(people)
            out.true_person_frames += len(pids)
            detected = np.array([p.position for p in fp.people]).reshape(-1, 3)
            true_roots = np.array([people[i][1] for i in pids]).reshape(-1, 3)
            for k, j in match_people(detected, true_roots, match_radius_m):
                det = fp.people[k]
                angles, root = people[pids[j]]
                out.matched_person_frames += 1
                estimate = np.asarray(det.position, dtype=np.float64)
                _, usable, skipped = person_views(fp, det.id, estimate, seq.rig, library, config.hypotheses)
                for reason in skipped.values():
                    key = "too few edge pixels" if reason.endswith("edge pixels") else reason.split(" deg ")[0]
                    out.skipped_views[key] = out.skipped_views.get(key, 0) + 1
                for v in usable:
                    mine.append(scene_sample(library, index, v.canvas, v.camera, angles, root))
                    out.views += 1


def split_sequences(names: Sequence[str], hold_out_every: int) -> tuple[list[str], list[str]]:
    """Fitting and held-out sequence names: every ``hold_out_every``-th name (sorted) is held out.

    ``hold_out_every = 0`` holds nothing out.
    """
    if hold_out_every < 0 or hold_out_every == 1:
        raise ValueError(f"hold_out_every must be 0 (none) or at least 2, got {hold_out_every}")
    ordered = sorted(names)
    if hold_out_every == 0:
        return ordered, []
    held = [n for i, n in enumerate(ordered) if i % hold_out_every == hold_out_every - 1]
    return [n for n in ordered if n not in held], held


def _by_set(library: Library, samples: Sequence[Sample]) -> list[list[Sample]]:
    out: list[list[Sample]] = [[] for _ in library.sets]
    for s in samples:
        out[s.canvas.elevation_set].append(s)
    return out


def fit_scene_thresholds(
    library: Library,
    fit: Sequence[Sample],
    held_out: Sequence[Sample],
    n_best: int = N_BEST,
    min_views: int = 50,
    index: Any = None,
) -> tuple[Library, list[dict[str, Any]]]:
    """Thresholds of every elevation set from the fitting samples, and the held-out traversal before and after.

    A set with fewer than ``min_views`` fitting samples keeps its thresholds (a survival quantile of a
    handful of distances is their maximum, not a quantile) and says so under ``training``. ``index``
    is the grid's :func:`~services.hypotheses.training.pose_index` when the caller has it already.

    Returns
    -------
    library : Library
        The same library with the new thresholds (sets without fitting samples keep theirs).
    stats : list of dict, one per elevation set
        ``thresholds_px`` (new), ``previous_thresholds_px``, ``training`` (n, reachable, quantile,
        median distance per level, ``leaf_quantile_px``) and, with held-out samples,
        ``validation`` ``{"before": ..., "after": ...}`` (:func:`services.hypotheses.training.validate`).
    """
    params = library.params
    index = pose_index(library.grid) if index is None else index
    fit_sets, held_sets = _by_set(library, fit), _by_set(library, held_out)
    sets = list(library.sets)
    stats: list[dict[str, Any]] = []
    for e, eset in enumerate(library.sets):
        entry: dict[str, Any] = {
            "elevation_deg": math.degrees(eset.elevation),
            "previous_thresholds_px": [float(t) for t in eset.thresholds],
        }
        trained = eset
        if 0 < len(fit_sets[e]) < min_views:
            entry["training"] = {
                "source": "scenes",
                "n": len(fit_sets[e]),
                "kept_previous": f"only {len(fit_sets[e])} views to fit on (at least {min_views} needed)",
            }
        elif fit_sets[e]:
            dist = level_distances(library, eset, node_parents(eset), fit_sets[e])
            reach = ~np.isnan(dist[:, 0])
            entry["training"] = {
                "source": "scenes",
                "n": len(fit_sets[e]),
                "reachable": int(reach.sum()),
                "quantile": params.threshold_quantile,
            }
            if reach.any():
                thr = thresholds_from(dist, params.threshold_quantile, params.threshold_margin)
                trained = dataclasses.replace(eset, thresholds=thr)
                entry["training"]["median_distance_px"] = [
                    float(np.nanmedian(dist[:, k])) for k in range(dist.shape[1])
                ]
                entry["training"]["leaf_quantile_px"] = float(np.nanquantile(dist[:, -1], params.threshold_quantile))
        entry["thresholds_px"] = [float(t) for t in trained.thresholds]
        if held_sets[e]:
            before = validate(library, eset, held_sets[e], n_best=n_best, index=index)
            lib_e = dataclasses.replace(library, sets=tuple(trained if k == e else s for k, s in enumerate(sets)))
            after = validate(lib_e, trained, held_sets[e], n_best=n_best, index=index)
            entry["validation"] = {"before": before, "after": after}
        sets[e] = trained
        stats.append(entry)
    return dataclasses.replace(library, sets=tuple(sets)), stats


def refitted_header(
    header: dict[str, Any], stats: Sequence[dict[str, Any]], provenance: dict[str, Any]
) -> dict[str, Any]:
    """A library header with the scene-trained thresholds (its content hash still the old library's:
    :func:`services.io.library.rehashed` gives the new one).

    Each elevation set keeps its render-trained statistics under ``training_renders`` and
    ``validation_renders``; ``thresholds`` records how the new ones were made.
    """
    out = dict(header)
    sets = []
    for old, new in zip(header["elevation_sets"], stats, strict=True):
        s = dict(old)
        if "training_renders" not in s:
            s["training_renders"] = s.get("training")
            s["validation_renders"] = s.get("validation")
        s["thresholds_px"] = new["thresholds_px"]
        if "training" in new and "kept_previous" in new["training"]:
            s["training_scenes"] = new["training"]
        elif "training" in new:
            s["training"] = new["training"]
        if "validation" in new:
            s["validation"] = new["validation"]["after"]
            s["validation_scenes"] = new["validation"]
        sets.append(s)
    out["elevation_sets"] = sets
    out["thresholds"] = provenance
    return out
