"""``posetrellis bench hypotheses``: candidate recall, errors, work and speed of hypothesis generation.

Per library given (``--library``, repeatable) and per frame of the data:

* the fraction of people-frames whose candidate set holds a pose within 10 cm and within 15 cm
  (Eq. 8: the mean distance over the 8 joints, root included) of the truth;
* the mean error of the best-ranked candidate, and of the best candidate in the set (the oracle);
* candidates per person and frame;
* tree nodes visited and template evaluations per view, against the library's exemplar count
  (a log-log slope below 1 is the paper's sub-linear growth; the fitted line is extrapolated to the
  paper's 180,000 exemplars);
* milliseconds per view (tree matching, and matching plus 3D candidates) and per triplet, on one core
  (CPU time of this process, so that other load on the machine inflates it as little as possible).

Data: ``--data`` is a sequence or a folder of sequences (``groundtruth.json`` required). Regions of
interest come from pre-processing (``--rois preprocess``, :func:`services.preprocess.preprocess_chunk`)
or from the true masks and torso centres (``--rois truth``: ``masks/`` and ``groundtruth.json``, the
root estimate perturbed by ``--root-noise``). ``--synthetic N`` renders N frames of the body model
itself in the default rig (procedural motion) with ground-truth regions instead, needing no data.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths

PAPER_EXEMPLARS = 180_000
FloatArray = NDArray[np.float64]


def register_bench(bsub: Any) -> None:
    """Add the ``hypotheses`` benchmark to the ``bench`` sub-commands."""
    p = bsub.add_parser(
        "hypotheses",
        help="hypothesis generation: candidates within 10/15 cm, errors, nodes visited, ms per view",
        description=(
            "Match the exemplar libraries' template trees in every view and generate 3D candidates (paper section "
            "3.4); print the fraction of frames whose candidates hold a pose within 10 and 15 cm of the truth (Eq. 8), "
            "the best candidate's mean error, candidates per frame, tree nodes visited against library size, and "
            "milliseconds per view and per triplet on one core."
        ),
    )
    p.add_argument("--data", metavar="DIR", help="a sequence or a folder of sequences with groundtruth.json")
    p.add_argument("--synthetic", type=int, metavar="N", help="instead of --data: N rendered frames of the body model")
    p.add_argument(
        "--library",
        action="append",
        required=True,
        metavar="DIR",
        help="a library folder (repeatable; each is benchmarked on the same frames)",
    )
    p.add_argument(
        "--rois",
        choices=("preprocess", "truth"),
        default="preprocess",
        help="regions of interest from pre-processing or from masks/ and the ground truth",
    )
    p.add_argument("--frames", type=int, default=30, help="frames per sequence (from the first; default 30)")
    p.add_argument("--stride", type=int, default=3, help="evaluate every STRIDE-th of them (default 3)")
    p.add_argument(
        "--root-noise",
        type=float,
        default=0.03,
        help="root estimate noise (m) with --rois truth and --synthetic (default 0.03)",
    )
    p.add_argument("--config", metavar="FILE", help="a HypothesisConfig as JSON")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one HypothesisConfig parameter (VALUE is JSON, else a string); repeatable",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --synthetic and of the root noise (default 0)")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.set_defaults(handler=_bench)


@dataclass
class _Frame:
    source: str
    rig: Any
    preprocess: Any
    truth: dict[int, FloatArray]


def _config(args: argparse.Namespace) -> Any:
    from services.hypotheses.config import HypothesisConfig

    d: dict[str, Any] = {}
    if args.config:
        try:
            d = json.loads(Path(args.config).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CliError(f"--config {args.config}: {exc}") from None
        if not isinstance(d, dict):
            raise CliError(f"--config {args.config}: expected a JSON object")
    d = parse_sets(args.set, d)
    return HypothesisConfig.from_dict(d)


def _truth_views(seq: Any, index: int, truth: dict[int, FloatArray], rng: np.random.Generator, noise: float) -> Any:
    """An ideal pre-processing from ``masks/`` and the true torso centres."""
    import cv2

    from services.preprocess.config import PreprocessConfig
    from services.preprocess.grid import pixels_per_metre
    from services.preprocess.results import FramePreprocess, PersonDetection, PersonView
    from services.preprocess.views import roi_edges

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
            if not ok or not m.any():
                views.append(
                    PersonView(pid, cam.name, (0, 0, 0, 0), 1.0, np.zeros((0, 0), bool), np.zeros((0, 0), bool), False)
                )
                continue
            ys, xs = np.nonzero(m)
            lo, hi = np.array([xs.min(), ys.min()], float), np.array([xs.max(), ys.max()], float)
            g = cfg.roi_margin * (hi - lo)
            u0, v0 = max(0, int(lo[0] - g[0])), max(0, int(lo[1] - g[1]))
            u1, v1 = min(cam.width, int(hi[0] + g[0]) + 1), min(cam.height, int(hi[1] + g[1]) + 1)
            box = (u0, v0, u1 - u0, v1 - v0)
            mask = m[v0:v1, u0:u1]
            scale = cfg.target_pixels_per_metre / pixels_per_metre(cam, est)
            views.append(
                PersonView(pid, cam.name, box, float(scale), mask, roi_edges(images[cam.name], box, mask, cfg), True)
            )
    return FramePreprocess(index=index, people=tuple(people), views=tuple(views), foreground=masks)


def _data_frames(args: argparse.Namespace) -> Iterator[_Frame]:
    from services.io.sequence import open_sequence
    from services.preprocess import PreprocessConfig, chunk_bounds, preprocess_chunk

    rng = np.random.default_rng(args.seed)
    for path in sequence_paths(args.data):
        with open_sequence(path) as seq:
            if seq.groundtruth is None:
                raise CliError(f"{path}: no groundtruth.json to compare with")
            indices = seq.indices[: args.frames]
            chosen = set(indices[:: args.stride])
            gt = seq.groundtruth
            if args.rois == "truth":
                if not seq.has_masks:
                    raise CliError(f"{path}: --rois truth needs masks/")
                for i in sorted(chosen):
                    truth = gt.people(i)
                    yield _Frame(path.name, seq.rig, _truth_views(seq, i, truth, rng, args.root_noise), truth)
                continue
            cfg = PreprocessConfig()
            backgrounds = {c: seq.background_frames(c) for c in seq.cameras}
            for chunk in chunk_bounds(indices, cfg):
                for res in preprocess_chunk(
                    seq.read_frame,
                    seq.rig,
                    chunk,
                    seq.indices,
                    cfg,
                    backgrounds=backgrounds if any(backgrounds.values()) else None,
                ):
                    if res.index in chosen:
                        yield _Frame(path.name, seq.rig, res, gt.people(res.index))


def _synthetic_frames(args: argparse.Namespace) -> Iterator[_Frame]:
    from services.body.model import forward_kinematics
    from services.geometry.rigs import default_rig
    from services.hypotheses.scenes import render_views, textured_background
    from services.motion.procedural import procedural_motion
    from services.render.model import ModelRenderer

    rig = default_rig()
    rng = np.random.default_rng(args.seed)
    n = int(args.synthetic)
    motion = procedural_motion(seconds=max(1.0, n * args.stride / 20.0), fps=20.0, seed=1000 + args.seed)
    renderer = ModelRenderer()
    backgrounds = {c.name: textured_background(c.width, c.height, rng) for c in rig.cameras}
    for k in range(n):
        i = min(k * args.stride, motion.n_frames - 1)
        pose = motion.angles[i]
        root = np.array([motion.pelvis[i, 0], motion.pelvis[i, 1], 1.15])
        fr = render_views(
            rig,
            pose[None],
            root[None],
            rng,
            root_noise_m=args.root_noise,
            renderer=renderer,
            index=k,
            backgrounds=backgrounds,
        )
        yield _Frame("synthetic", rig, fr.preprocess, {0: forward_kinematics(pose, root)[0]})


def _slope(x: list[float], y: list[float]) -> float | None:
    if len(x) < 2 or len(set(x)) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _bench(args: argparse.Namespace) -> int:
    from services.body.model import forward_kinematics, joint_distance
    from services.hypotheses.candidates import generate_candidates
    from services.hypotheses.library import load_library

    if (args.data is None) == (args.synthetic is None):
        raise CliError("give either --data DIR or --synthetic N")
    if args.frames < 1 or args.stride < 1 or (args.synthetic is not None and args.synthetic < 1):
        raise CliError("--frames, --stride and --synthetic must be positive")
    config = _config(args)
    libs = [load_library(p) for p in args.library]
    frames = list(_synthetic_frames(args) if args.synthetic is not None else _data_frames(args))
    if not frames:
        raise CliError("no frames to evaluate")
    rows: list[dict[str, Any]] = []
    for path, lib in zip(args.library, libs, strict=True):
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
            for det in fr.preprocess.people:
                c = out.get(det.id)
                for st in c.stats["views"].values() if c is not None else []:
                    ms_view.append(st["cpu_ms_total"])
                    ms_match.append(st["cpu_ms_match"])
                    visited.append(st["nodes_visited"])
                    evals.append(st["evaluations"])
            for joints in fr.truth.values():
                # the detection nearest to this true person (within 0.5 m) answers for it
                dets = [d for d in fr.preprocess.people if np.linalg.norm(d.position - joints[0]) < 0.5]
                if not dets:
                    missed += 1
                    best_err.append(math.nan)
                    oracle.append(math.nan)
                    n_cand.append(0)
                    continue
                det = min(dets, key=lambda d: float(np.linalg.norm(d.position - joints[0])))
                c = out[det.id]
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
        rows.append(
            {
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
        )
    xs = [float(np.mean(r["exemplars_per_set"])) for r in rows if r["nodes_visited_per_view"]]
    ys = [float(r["nodes_visited_per_view"]) for r in rows if r["nodes_visited_per_view"]]
    slope = _slope(xs, ys)
    scaling: dict[str, Any] = {"exemplars_per_set": xs, "nodes_visited_per_view": ys, "log_log_slope": slope}
    if slope is not None:
        c0 = float(np.exp(np.mean(np.log(ys)) - slope * np.mean(np.log(xs))))
        per_set = PAPER_EXEMPLARS / 2
        scaling["paper_exemplars_per_set"] = per_set
        scaling["paper_nodes_visited_extrapolated"] = c0 * per_set**slope
    _print(rows, scaling, config, len(frames), args)
    if args.json:
        from services.io.files import write_json

        write_json(
            args.json,
            {
                "frames": len(frames),
                "config": config.to_dict(),
                "rows": rows,
                "scaling": scaling,
                "rois": "synthetic" if args.synthetic else args.rois,
            },
        )
    return 0


def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _print(
    rows: list[dict[str, Any]], scaling: dict[str, Any], config: Any, n_frames: int, args: argparse.Namespace
) -> None:
    source = f"{args.synthetic} synthetic frames" if args.synthetic else f"{n_frames} frames, ROIs from {args.rois}"
    print(f"hypothesis generation, {source}, N_i = {config.n_best}, at most {config.max_candidates} candidates")
    head = (
        f"{'library':<10}{'poses':>11}{'exemplars':>11}{'<=10cm':>8}{'<=15cm':>8}{'best cm':>9}{'oracle cm':>10}"
        f"{'cands':>7}{'nodes/view':>11}{'ms match':>9}{'ms/view':>9}{'ms/triplet':>11}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['preset']:<10}{r['poses']:>11,}{sum(r['exemplars_per_set']):>11,}"
            f"{_fmt(r['within_10cm'], '.3f'):>8}{_fmt(r['within_15cm'], '.3f'):>8}"
            f"{_fmt(r['best_candidate_error_m'] and 100 * r['best_candidate_error_m'], '.1f'):>9}"
            f"{_fmt(r['oracle_error_m'] and 100 * r['oracle_error_m'], '.1f'):>10}"
            f"{_fmt(r['candidates_per_person'], '.0f'):>7}{_fmt(r['nodes_visited_per_view'], '.0f'):>11}"
            f"{_fmt(r['ms_match_per_view'], '.1f'):>9}{_fmt(r['ms_per_view'], '.1f'):>9}"
            f"{_fmt(r['ms_per_triplet_cpu'], '.0f'):>11}"
        )
    if scaling.get("log_log_slope") is not None:
        print(
            f"nodes visited grow as (exemplars per set)^{scaling['log_log_slope']:.2f}"
            f" ({'sub-linear' if scaling['log_log_slope'] < 1 else 'not sub-linear'}); extrapolated to the paper's "
            f"{PAPER_EXEMPLARS:,} exemplars ({scaling['paper_exemplars_per_set']:,.0f} per set): "
            f"{scaling['paper_nodes_visited_extrapolated']:,.0f} nodes per view"
        )
    sys.stdout.flush()
