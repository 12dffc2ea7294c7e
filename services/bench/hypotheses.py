"""Candidate recall, errors, work and speed of hypothesis generation (``posetrellis bench hypotheses``).

Per library given and per frame of the data:

* the fraction of people-frames whose candidate set holds a pose within 10 cm and within 15 cm
  (Eq. 8: the mean distance over the 8 joints, root included) of the truth;
* the mean error of the best-ranked candidate, and of the best candidate in the set (the oracle);
* candidates per person and frame;
* tree nodes visited and template evaluations per view, against the library's exemplar count
  (a log-log slope below 1 is the paper's sub-linear growth; the fitted line is extrapolated to the
  paper's 180,000 exemplars);
* milliseconds per view (tree matching, and matching plus 3D candidates) and per triplet, on one core
  (CPU time of this process, so that other load on the machine inflates it as little as possible).

A true person is answered by the detection matched to it (:func:`services.pipeline.evaluate.match_people`,
within :data:`MATCH_RADIUS_M`); a true person without one counts as a missed detection.

Data: sequences with ``groundtruth.json``. Regions of interest come from pre-processing
(``rois="preprocess"``, :func:`services.pipeline.frames.sequence_frames`) or from the true masks and
torso centres (``rois="truth"``: ``masks/`` and ``groundtruth.json``, the root estimate perturbed by
``root_noise``). ``synthetic=N`` renders N frames of the body model itself in the default rig
(procedural motion) with ground-truth regions instead (:mod:`services.bench.scenes`), needing no data.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.bench.report import BenchReport

PAPER_EXEMPLARS = 180_000
MATCH_RADIUS_M = 0.5
"""Farthest detection (metres from the true torso centre) that answers for a true person."""
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame to generate hypotheses on: its pre-processing and the true joints of its people."""

    source: str
    rig: Any
    preprocess: Any
    truth: Mapping[int, FloatArray]


def bench_hypotheses(
    libraries: Sequence[str | Path],
    config: Any,
    *,
    data: Sequence[Path] | None = None,
    synthetic: int | None = None,
    rois: str = "preprocess",
    frames: int = 30,
    stride: int = 3,
    root_noise: float = 0.03,
    seed: int = 0,
) -> BenchReport:
    """Generate candidates with each library on the same frames and measure them against the truth.

    Parameters
    ----------
    libraries : sequence of library folders
    config : HypothesisConfig
    data : sequence of Path, optional
        Sequences with ``groundtruth.json`` (exactly one of ``data`` and ``synthetic``).
    synthetic : int, optional
        Instead of ``data``: this many rendered frames of the body model.
    rois : {"preprocess", "truth"}
        Regions of interest from pre-processing, or from ``masks/`` and the ground truth.
    frames, stride : int
        The first ``frames`` frames of each sequence, every ``stride``-th of them evaluated.
    root_noise : float, metres
        Root estimate noise with ``rois="truth"`` and ``synthetic``.
    seed : int
        Seed of the synthetic frames and of the root noise.

    Returns
    -------
    BenchReport
        ``document``: ``frames``, ``config``, ``rows`` (one per library), ``scaling``, ``rois``.
    """
    from services.hypotheses import load_library

    if (data is None) == (synthetic is None):
        raise ValueError("give either data or synthetic")
    if frames < 1 or stride < 1 or (synthetic is not None and synthetic < 1):
        raise ValueError("frames, stride and synthetic must be positive")
    if rois not in ("preprocess", "truth"):
        raise ValueError(f"rois must be 'preprocess' or 'truth', got {rois!r}")
    libs = [load_library(p) for p in libraries]
    if synthetic is not None:
        chosen = list(synthetic_frames(synthetic, stride, root_noise, seed))
    else:
        chosen = list(data_frames(data or [], rois, frames, stride, root_noise, seed))
    if not chosen:
        raise ValueError("no frames to evaluate")
    rows = [_measure_library(path, lib, chosen, config) for path, lib in zip(libraries, libs, strict=True)]
    scaling = scaling_figures(rows)
    source = f"{synthetic} synthetic frames" if synthetic else f"{len(chosen)} frames, ROIs from {rois}"
    document = {
        "frames": len(chosen),
        "config": config.to_dict(),
        "rows": rows,
        "scaling": scaling,
        "rois": "synthetic" if synthetic else rois,
    }
    return BenchReport(tuple(table_lines(rows, scaling, config, source)), document)


# -- frames ------------------------------------------------------------------------------------------------
def truth_views(seq: Any, index: int, truth: Mapping[int, FloatArray], rng: np.random.Generator, noise: float) -> Any:
    """An ideal pre-processing of one frame from ``masks/`` and the true torso centres.

    Parameters
    ----------
    seq : Sequence
        With masks.
    index : int
    truth : mapping of person id to (8, 3) float array, metres (root first)
    rng : numpy Generator
        Root estimate noise.
    noise : float, metres
        Its standard deviation per axis.

    Returns
    -------
    FramePreprocess
    """
    import cv2

    from services.preprocess.config import PreprocessConfig
    from services.preprocess.grid import pixels_per_metre
    from services.preprocess.results import FramePreprocess, PersonDetection, PersonView
    from services.preprocess.views import mask_roi, roi_edges

    cfg = PreprocessConfig()
    people, views = [], []
    images = {c: seq.read_frame(c, index) for c in seq.cameras}
    masks = {c: seq.read_mask(c, index) for c in seq.cameras}
    for pid, joints in sorted(truth.items()):
        est = joints[0] + rng.normal(0.0, noise, size=3)
        people.append(
            PersonDetection(
                id=pid,
                position=est,
                lower=est - np.array([0.4, 0.4, 1.2]),
                upper=est + np.array([0.4, 0.4, 0.7]),
                height_m=float(est[2] + 0.6),
                n_voxels=0,
            )
        )
        for cam in seq.rig.cameras:
            m = masks[cam.name]
            n, lab = cv2.connectedComponents(m.astype(np.uint8))
            u = cam.project(joints[0])[0]
            ok = cam.depth(joints[0])[0] > 0.1 and cam.in_image(u[None])[0]
            if n > 2 and ok:
                # several people share one mask: keep the component nearest to this person's torso
                ys, xs = np.nonzero(lab)
                k = lab[ys, xs][np.argmin((xs - u[0]) ** 2 + (ys - u[1]) ** 2)]
                m = lab == k
            box = mask_roi(m, cfg.roi_margin) if ok else (0, 0, 0, 0)
            u0, v0, w, h = box
            if w == 0 or h == 0:
                views.append(
                    PersonView(pid, cam.name, (0, 0, 0, 0), 1.0, np.zeros((0, 0), bool), np.zeros((0, 0), bool), False)
                )
                continue
            mask = m[v0 : v0 + h, u0 : u0 + w]
            scale = cfg.target_pixels_per_metre / pixels_per_metre(cam, est)
            views.append(
                PersonView(pid, cam.name, box, float(scale), mask, roi_edges(images[cam.name], box, mask, cfg), True)
            )
    return FramePreprocess(index=index, people=tuple(people), views=tuple(views), foreground=masks)


def data_frames(
    paths: Sequence[Path], rois: str, frames: int, stride: int, root_noise: float, seed: int
) -> Iterator[Frame]:
    """Every ``stride``-th of the first ``frames`` frames of each sequence, with ROIs from ``rois``."""
    from services.io.sequence import open_sequence
    from services.pipeline.frames import sequence_frames
    from services.preprocess import PreprocessConfig

    rng = np.random.default_rng(seed)
    for path in paths:
        with open_sequence(path) as seq:
            if seq.groundtruth is None:
                raise ValueError(f"{path}: no groundtruth.json to compare with")
            indices = seq.indices[:frames]
            chosen = set(indices[::stride])
            gt = seq.groundtruth
            if rois == "truth":
                if not seq.has_masks:
                    raise ValueError(f"{path}: --rois truth needs masks/")
                for i in sorted(chosen):
                    truth = gt.people(i)
                    yield Frame(path.name, seq.rig, truth_views(seq, i, truth, rng, root_noise), truth)
                continue
            for frame in sequence_frames(seq, PreprocessConfig(), indices, keep=chosen):
                yield Frame(path.name, seq.rig, frame.preprocess, frame.truth or {})


def synthetic_frames(n: int, stride: int, root_noise: float, seed: int) -> Iterator[Frame]:
    """``n`` rendered frames of the body model in procedural motion, ``stride`` motion frames apart."""
    from services.bench.scenes import render_views, textured_background
    from services.body.model import forward_kinematics
    from services.geometry.rigs import default_rig
    from services.motion.procedural import procedural_motion
    from services.render.model import ModelRenderer

    rig = default_rig()
    rng = np.random.default_rng(seed)
    motion = procedural_motion(seconds=max(1.0, n * stride / 20.0), fps=20.0, seed=1000 + seed)
    renderer = ModelRenderer()
    backgrounds = {c.name: textured_background(c.width, c.height, rng) for c in rig.cameras}
    for k in range(n):
        i = min(k * stride, motion.n_frames - 1)
        pose = motion.angles[i]
        root = np.array([motion.pelvis[i, 0], motion.pelvis[i, 1], 1.15])
        fr = render_views(
            rig,
            pose[None],
            root[None],
            rng,
            root_noise_m=root_noise,
            renderer=renderer,
            index=k,
            backgrounds=backgrounds,
        )
        yield Frame("synthetic", rig, fr.preprocess, {0: forward_kinematics(pose, root)[0]})


# -- measures ----------------------------------------------------------------------------------------------
def _measure_library(path: str | Path, lib: Any, frames: list[Frame], config: Any) -> dict[str, Any]:
    from services.body.model import forward_kinematics, joint_distance
    from services.hypotheses import generate_candidates
    from services.pipeline.evaluate import match_people

    generate_candidates(frames[0].preprocess, frames[0].rig, lib, config)  # compile and build the look-up once
    within10 = within15 = 0
    best_err: list[float] = []
    oracle: list[float] = []
    n_cand: list[int] = []
    ms_view: list[float] = []
    ms_match: list[float] = []
    ms_triplet: list[float] = []
    visited: list[int] = []
    evals: list[int] = []
    missed = 0
    for fr in frames:
        t0 = time.process_time()
        out = generate_candidates(fr.preprocess, fr.rig, lib, config)
        ms_triplet.append(1000 * (time.process_time() - t0))
        dets = list(fr.preprocess.people)
        for det in dets:
            c = out.get(det.id)
            for st in c.stats["views"].values() if c is not None else []:
                ms_view.append(st["cpu_ms_total"])
                ms_match.append(st["cpu_ms_match"])
                visited.append(st["nodes_visited"])
                evals.append(st["evaluations"])
        tids = list(fr.truth)
        positions = np.array([d.position for d in dets]).reshape(-1, 3)
        true_roots = np.array([fr.truth[t][0] for t in tids]).reshape(-1, 3)
        answering = {j: k for k, j in match_people(positions, true_roots, MATCH_RADIUS_M)}
        for j, tid in enumerate(tids):
            joints = fr.truth[tid]
            if j not in answering:
                missed += 1
                best_err.append(math.nan)
                oracle.append(math.nan)
                n_cand.append(0)
                continue
            c = out[dets[answering[j]].id]
            n_cand.append(len(c))
            if len(c) == 0:
                best_err.append(math.nan)
                oracle.append(math.nan)
                continue
            d = joint_distance(forward_kinematics(c.poses, c.roots), joints[None])
            best_err.append(float(d[0]))
            oracle.append(float(d.min()))
            within10 += bool(d.min() <= 0.10)
            within15 += bool(d.min() <= 0.15)
    n = len(best_err)
    sizes = [s.n_exemplars for s in lib.sets]
    return {
        "library": str(path),
        "preset": lib.params.preset,
        "library_id": lib.id,
        "poses": lib.n_poses,
        "exemplars_per_set": sizes,
        "people_frames": n,
        "missed_detections": missed,
        "within_10cm": within10 / n if n else None,
        "within_15cm": within15 / n if n else None,
        "best_candidate_error_m": float(np.nanmean(best_err)) if n and not np.all(np.isnan(best_err)) else None,
        "oracle_error_m": float(np.nanmean(oracle)) if n and not np.all(np.isnan(oracle)) else None,
        "candidates_per_person": float(np.mean(n_cand)) if n_cand else None,
        "nodes_visited_per_view": float(np.mean(visited)) if visited else None,
        "tree_nodes_per_set": [s.n_nodes for s in lib.sets],
        "evaluations_per_view": float(np.mean(evals)) if evals else None,
        "ms_match_per_view": float(np.mean(ms_match)) if ms_match else None,
        "ms_per_view": float(np.mean(ms_view)) if ms_view else None,
        "ms_per_triplet_cpu": float(np.mean(ms_triplet)),
        "ms_per_triplet_cpu_median": float(np.median(ms_triplet)),
    }


def log_log_slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Slope of the least-squares line through ``(log x, log y)``; None with fewer than two distinct x."""
    if len(x) < 2 or len(set(x)) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def scaling_figures(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Nodes visited per view against exemplars per set over the libraries, and the paper-size extrapolation."""
    xs = [float(np.mean(r["exemplars_per_set"])) for r in rows if r["nodes_visited_per_view"]]
    ys = [float(r["nodes_visited_per_view"]) for r in rows if r["nodes_visited_per_view"]]
    slope = log_log_slope(xs, ys)
    scaling: dict[str, Any] = {"exemplars_per_set": xs, "nodes_visited_per_view": ys, "log_log_slope": slope}
    if slope is not None:
        c0 = float(np.exp(np.mean(np.log(ys)) - slope * np.mean(np.log(xs))))
        per_set = PAPER_EXEMPLARS / 2
        scaling["paper_exemplars_per_set"] = per_set
        scaling["paper_nodes_visited_extrapolated"] = c0 * per_set**slope
    return scaling


# -- figures -----------------------------------------------------------------------------------------------
def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def table_lines(rows: Sequence[Mapping[str, Any]], scaling: Mapping[str, Any], config: Any, source: str) -> list[str]:
    """The printed table: one row per library, then the growth of the work with the library's size."""
    out = [f"hypothesis generation, {source}, N_i = {config.n_best}, at most {config.max_candidates} candidates"]
    out.append(
        f"{'library':<10}{'poses':>11}{'exemplars':>11}{'<=10cm':>8}{'<=15cm':>8}{'best cm':>9}{'oracle cm':>10}"
        f"{'cands':>7}{'nodes/view':>11}{'ms match':>9}{'ms/view':>9}{'ms/triplet':>11}"
    )
    for r in rows:
        out.append(
            f"{r['preset']:<10}{r['poses']:>11,}{sum(r['exemplars_per_set']):>11,}"
            f"{_fmt(r['within_10cm'], '.3f'):>8}{_fmt(r['within_15cm'], '.3f'):>8}"
            f"{_fmt(r['best_candidate_error_m'] and 100 * r['best_candidate_error_m'], '.1f'):>9}"
            f"{_fmt(r['oracle_error_m'] and 100 * r['oracle_error_m'], '.1f'):>10}"
            f"{_fmt(r['candidates_per_person'], '.0f'):>7}{_fmt(r['nodes_visited_per_view'], '.0f'):>11}"
            f"{_fmt(r['ms_match_per_view'], '.1f'):>9}{_fmt(r['ms_per_view'], '.1f'):>9}"
            f"{_fmt(r['ms_per_triplet_cpu'], '.0f'):>11}"
        )
    if scaling.get("log_log_slope") is not None:
        out.append(
            f"nodes visited grow as (exemplars per set)^{scaling['log_log_slope']:.2f}"
            f" ({'sub-linear' if scaling['log_log_slope'] < 1 else 'not sub-linear'}); extrapolated to the paper's "
            f"{PAPER_EXEMPLARS:,} exemplars ({scaling['paper_exemplars_per_set']:,.0f} per set): "
            f"{scaling['paper_nodes_visited_extrapolated']:,.0f} nodes per view"
        )
    return out
