"""``posetrellis fit likelihoods`` (verification's gammas and clustering threshold, on training sequences),
``posetrellis fit thresholds`` (the template tree's thresholds, on training sequences) and
``posetrellis fit motion`` (the motion model, on the training motion-capture clips) and
``posetrellis fit occupancy`` (the exemplar library's learned plausibility model, on the same clips)."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths


def register(sub: Any) -> None:
    p = sub.add_parser("fit", help="fit models on training data")
    fsub = p.add_subparsers(dest="fit_command", metavar="WHAT", parser_class=type(p))
    fsub.required = True
    f = fsub.add_parser(
        "likelihoods",
        help="fit the shape, per-part and texture gammas (and the clustering threshold) on training sequences",
        description=(
            "Pre-process training sequences (groundtruth_angles.json required), measure the true poses' shape "
            "distances per camera (Eq. 6 terms), per part, and texture distances (Eq. 7, texture acquired "
            "--texture-lag frames earlier), and fit gamma distributions by maximum likelihood. With --library, "
            "also verify each frame's candidates exhaustively and choose the hypothesis-clustering threshold by "
            "cross-validation over the sequences. Only training data: a sequence made from a benchmark clip of "
            "the split file (its synth.json says) is refused, and so is one without synth.json unless "
            "--allow-unlabelled. Writes the artifact (with its provenance) to --out."
        ),
    )
    f.add_argument(
        "--data", action="append", required=True, metavar="DIR", help="a sequence or a folder of them (repeatable)"
    )
    f.add_argument("--out", required=True, metavar="FILE", help="where to write the likelihoods JSON")
    f.add_argument("--library", metavar="DIR", help="exemplar library: also cross-validate the clustering threshold")
    f.add_argument("--frames", type=int, default=None, metavar="N", help="use the first N frames of each sequence")
    f.add_argument("--stride", type=int, default=3, metavar="S", help="use every S-th frame (default 3)")
    f.add_argument(
        "--texture-lag", type=int, default=5, metavar="L", help="texture acquired L frames earlier (default 5)"
    )
    f.add_argument(
        "--adapt-quantile",
        type=float,
        default=0.5,
        metavar="Q",
        help="texture adaptation threshold recorded with the per-part gammas: a part adapts from a pose that fits "
        "at least as well as this quantile of the true poses' part distances (default 0.5)",
    )
    f.add_argument(
        "--tolerance-cm", type=float, default=0.5, help="clustering may cost at most this top-1 error (default 0.5)"
    )
    f.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="measure with one VerifyConfig parameter overridden (VALUE is JSON, else a string); repeatable",
    )
    f.add_argument(
        "--allow-unlabelled", action="store_true", help="accept sequences without synth.json (your own captures)"
    )
    f.add_argument("--no-progress", action="store_true")
    f.set_defaults(handler=_fit_likelihoods)

    t = fsub.add_parser(
        "texture",
        help="refit the texture gamma from textures adapted along estimated trajectories of training sequences",
        description=(
            "Run stage 1 and st-det-pred's stage 2 on training sequences (groundtruth_angles.json required); each "
            "frame, measure the true pose's texture distance per camera under each track's adapted texture, fit "
            "the texture gamma by maximum likelihood and write --likelihoods (default: the packaged fit) with it "
            "replaced to --out. Only training data (as fit likelihoods)."
        ),
    )
    t.add_argument("--data", action="append", required=True, metavar="DIR", help="a sequence or a folder of them")
    t.add_argument("--library", required=True, metavar="DIR", help="exemplar library")
    t.add_argument("--likelihoods", metavar="FILE", help="the fit whose texture gamma is replaced (default packaged)")
    t.add_argument("--out", required=True, metavar="FILE")
    t.add_argument("--frames", type=int, default=None, metavar="N", help="the first N frames of each sequence")
    t.add_argument("--allow-unlabelled", action="store_true")
    t.set_defaults(handler=_fit_texture)

    t = fsub.add_parser(
        "thresholds",
        help="train the template tree's per-level thresholds on training sequences (realistic views)",
        description=(
            "Pre-process training sequences (groundtruth_angles.json required) as a job does, and record for "
            "every view that single-view matching uses the chamfer distance of the true pose's exemplar and its "
            "tree ancestors at the true torso centre; each level's threshold becomes the survival quantile of "
            "these (the library's `survival`). Every --hold-out-every-th sequence (by name) is held out and "
            "measures the traversal before and after: how often the true exemplar is among the 300 matches and "
            "the error of the best pose they group. Writes a copy of --library with the new thresholds to --out "
            "(the content hash covers no thresholds, so it stays the same). Only training data, as for "
            "`fit likelihoods`."
        ),
    )
    t.add_argument("--library", required=True, metavar="DIR", help="the exemplar library to retrain")
    t.add_argument(
        "--data", action="append", required=True, metavar="DIR", help="a sequence or a folder of them (repeatable)"
    )
    t.add_argument("--out", required=True, metavar="DIR", help="where to write the retrained library")
    t.add_argument("--frames", type=int, default=None, metavar="N", help="use the first N frames of each sequence")
    t.add_argument("--stride", type=int, default=3, metavar="S", help="use every S-th frame (default 3)")
    t.add_argument(
        "--hold-out-every",
        type=int,
        default=4,
        metavar="K",
        help="hold out every K-th sequence to validate (default 4; 0: none)",
    )
    t.add_argument(
        "--min-views",
        type=int,
        default=50,
        metavar="N",
        help="an elevation set with fewer fitting views keeps its thresholds (default 50)",
    )
    t.add_argument(
        "--allow-unlabelled", action="store_true", help="accept sequences without synth.json (your own captures)"
    )
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(handler=_fit_thresholds)

    m = fsub.add_parser(
        "motion",
        help="fit the motion model (Eq. 10) and the root's Kalman process noise on the training clips",
        description=(
            "Retarget the training clips of the split file (<data>/mocap; benchmark clips are refused) at --fps, "
            "fit the Gaussians on frame-to-frame changes of the root and of the torso, head and arm angles by "
            "maximum likelihood, fit the root's constant-velocity Kalman process noise, and fit how the "
            "covariances scale with the frame interval from the same clips at --rates. Writes the model (with "
            "its provenance) to --out."
        ),
    )
    m.add_argument("--data", required=True, metavar="DIR", help="the data folder holding mocap/")
    m.add_argument("--fps", type=float, required=True, help="the sequences' frame rate (synth's default is 20)")
    m.add_argument("--out", required=True, metavar="FILE", help="where to write the motion model JSON")
    m.add_argument(
        "--rates",
        metavar="LIST",
        help="frame rates of the frame-rate study, comma-separated (default 5,7.5,10,15,20,30; empty: none)",
    )
    m.add_argument("--clip", action="append", metavar="NAME", help="fit on this training clip only (repeatable)")
    m.set_defaults(handler=_fit_motion)

    o = fsub.add_parser(
        "occupancy",
        help="fit the library's learned plausibility model (the states real people take) on the training clips",
        description=(
            "Retarget the training clips of the split file (<data>/mocap; the benchmark clips are not read) at 20 "
            "fps, map every frame to its nearest states of the preset's discretisation (made canonical by the "
            "preset's rules) and keep, per arm (both arms pooled), torso tilt and head, the states at least "
            "--min-frames frames take, plus their neighbours within --margin states. Writes the model (with its "
            "provenance) to --out; the paper preset reads services/hypotheses/occupancy_paper.json."
        ),
    )
    o.add_argument("--data", required=True, metavar="DIR", help="the data folder holding mocap/")
    o.add_argument("--preset", choices=("paper",), default="paper", help="whose states and rules (default paper)")
    o.add_argument("--min-frames", type=int, default=2, help="frames a state needs to be kept (default 2)")
    o.add_argument("--margin", type=int, default=0, help="neighbouring states kept along each angle (default 0)")
    o.add_argument("--out", required=True, metavar="FILE", help="where to write the model JSON")
    o.set_defaults(handler=_fit_occupancy)


def sequence_folders(data: list[str]) -> list[Path]:
    """The sequence folders under each ``--data`` (a sequence itself, or a folder of them)."""
    out = [p for d in data for p in sequence_paths(d)]
    archives = [p for p in out if p.is_file()]
    if archives:
        raise CliError(f"{archives[0]}: fit needs sequence folders, not archives (extract it first)")
    return out


def check_training(folder: Path, allow_unlabelled: bool) -> None:
    """Refuse a sequence made from benchmark clips (never fit on benchmark data)."""
    from services.scene.synth import read_split

    meta = folder / "synth.json"
    if not meta.exists():
        if allow_unlabelled:
            return
        raise CliError(
            f"{folder}: no synth.json, so it cannot be told to be training data "
            "(use --allow-unlabelled for your own captures)"
        )
    doc = json.loads(meta.read_text(encoding="utf-8"))
    benchmark = {Path(c).name for c in read_split()["benchmark"]}
    used = {c for person in doc.get("people", []) for c in person.get("clips", [])}
    bad = sorted(used & benchmark)
    if bad:
        raise CliError(
            f"{folder}: made from benchmark clips ({', '.join(bad[:3])}); "
            "fit on training sequences only (synth --preset train)"
        )


def _over_frames(
    folders: list[Path], args: argparse.Namespace, desc: str
) -> Iterator[tuple[Path, Callable[[int], Any]]]:
    """Each folder with the update of one progress bar over the frames of all (``--frames`` of each at most)."""
    from tqdm import tqdm

    from services.io.sequence import load_sequence

    total = 0
    for f in folders:
        n = load_sequence(f).n_frames
        total += min(n, args.frames) if args.frames else n
    with tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, disable=True if args.no_progress else None) as bar:
        for f in folders:
            yield f, bar.update


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this fit."""
    parts = ["posetrellis", "fit", "likelihoods"]
    for d in args.data:
        parts += ["--data", d]
    parts += ["--out", args.out]
    if args.library:
        parts += ["--library", args.library]
    if args.frames:
        parts += ["--frames", str(args.frames)]
    parts += ["--stride", str(args.stride), "--texture-lag", str(args.texture_lag)]
    parts += ["--tolerance-cm", str(args.tolerance_cm)]
    for item in args.set:
        parts += ["--set", item]
    if args.allow_unlabelled:
        parts.append("--allow-unlabelled")
    return shlex.join(parts)


def _fit_likelihoods(args: argparse.Namespace) -> int:

    from services.hypotheses import load_library
    from services.io.likelihoods import write_likelihoods
    from services.pipeline.config import PipelineConfig
    from services.pipeline.fitting import Collected, collect
    from services.verify import GROUPS, Gamma, Likelihoods, VerifyConfig
    from services.verify.fit import ClusterRecord, cross_validate_margin, fit_likelihoods

    if args.stride < 1 or args.texture_lag < 1 or (args.frames is not None and args.frames < 1):
        raise CliError("--stride, --texture-lag and --frames must be at least 1")
    if not 0 < args.adapt_quantile < 1:
        raise CliError(f"--adapt-quantile must lie in (0, 1), got {args.adapt_quantile}")
    verify = VerifyConfig.from_dict(parse_sets(args.set))
    folders = sequence_folders(args.data)
    for f in folders:
        check_training(f, args.allow_unlabelled)
    library = load_library(args.library) if args.library else None
    # the distances do not depend on the likelihoods being fitted: a flat placeholder until they are
    flat = Gamma(1.0, 1.0)
    unfitted = Likelihoods(flat, {g: flat for g in GROUPS}, provenance={"about": "unfitted"})
    config = PipelineConfig(verify=verify, likelihoods=unfitted)
    out = Collected()
    start = time.perf_counter()
    for f, progress in _over_frames(folders, args, "fit likelihoods"):
        collect(f, config, library, out, args.frames, args.stride, args.texture_lag, progress=progress)
    provenance: dict[str, Any] = {
        "command": _command(args),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "sequences": out.sequences,
        "frames": out.frames,
        "person_frames": out.person_frames,
        "stride": args.stride,
        "texture_lag": args.texture_lag,
        "verify": config.verify.to_dict(),
        "preprocess": config.preprocess.to_dict(),
        "hypotheses": config.hypotheses.to_dict(),
        "seconds": round(time.perf_counter() - start, 1),
    }
    fitted = fit_likelihoods(out.samples, provenance)
    margin = None
    if library is not None:
        records = [
            ClusterRecord(
                c.group,
                fitted.shape_log_likelihood(np.nansum(c.views, axis=1), np.isfinite(c.views).sum(axis=1)),
                c.error_cm,
                c.labels,
                c.leaders,
            )
            for c in out.candidates
        ]
        cv = cross_validate_margin(records, tolerance_cm=args.tolerance_cm)
        margin = cv["margin"]
        provenance["library"] = {"path": str(Path(args.library).resolve()), "content_hash": library.content_hash}
        provenance["cross_validation"] = cv
    fitted = Likelihoods(fitted.shape, fitted.parts, fitted.texture, margin, provenance, args.adapt_quantile)
    write_likelihoods(fitted, args.out)
    print(
        f"fitted on {out.person_frames} person-frames of {len(out.sequences)} sequences "
        f"in {provenance['seconds']} s -> {args.out}"
    )
    print(
        f"  shape per camera: k={fitted.shape.k:.3f} theta={fitted.shape.theta:.3f} px "
        f"(mean {fitted.shape.mean:.2f}, n={fitted.shape.n})"
    )
    for g, gam in fitted.parts.items():
        print(f"  {g}: k={gam.k:.3f} theta={gam.theta:.3f} px (mean {gam.mean:.2f}, n={gam.n})")
    if fitted.texture is not None:
        t = fitted.texture
        print(f"  texture per camera: k={t.k:.3f} theta={t.theta:.4f} (mean {t.mean:.3f}, n={t.n})")
    from services.texture import part_thresholds

    thr = part_thresholds(fitted.parts, 3, args.adapt_quantile)
    print(
        f"  texture adaptation: quantile {args.adapt_quantile:g} of the true pose's part fit; per observation with "
        "3 cameras: " + ", ".join(f"{g} {t:.2f} nats" for g, t in zip(fitted.parts, thr, strict=True))
    )
    if margin is not None:
        h = provenance["cross_validation"]["held_out"]
        print(
            f"  clustering threshold {margin} nats "
            f"(cross-validated, {provenance['cross_validation']['folds']} folds): held-out "
            f"top-1 {h['top1_error_cm']:.1f} cm vs {h['exhaustive_top1_error_cm']:.1f} cm exhaustive, "
            f"agreement {h['agreement']:.2f}, speed-up {h['speedup']:.2f}x"
        )
    return 0


def _fit_texture(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from services.hypotheses import load_library
    from services.io.likelihoods import read_likelihoods, write_likelihoods
    from services.pipeline.config import LibraryRef, job_config
    from services.pipeline.fitting import collect_trajectory_texture
    from services.verify.gamma import fit_gamma

    folders = sequence_folders(args.data)
    for f in folders:
        check_training(f, args.allow_unlabelled)
    base = read_likelihoods(args.likelihoods) if args.likelihoods else read_likelihoods()
    library = load_library(args.library)
    config = job_config("st-det-pred", library=LibraryRef(str(args.library), library.content_hash), likelihoods=base)
    samples: list[float] = []
    start = time.perf_counter()
    person_frames = sum(collect_trajectory_texture(f, config, library, samples, args.frames) for f in folders)
    x = np.asarray(samples)
    if x.size < 2:
        raise CliError(f"only {x.size} texture samples: give more training frames")
    gamma = fit_gamma(np.maximum(x, 1e-3))
    provenance = dict(base.provenance)
    provenance["texture_refit"] = {
        "command": "posetrellis fit texture " + " ".join(shlex.quote(a) for a in sys.argv[3:]),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "sequences": [f.name for f in folders],
        "person_frames": person_frames,
        "samples": int(x.size),
        "library": {"path": str(Path(args.library).resolve()), "content_hash": library.content_hash},
        "before": None if base.texture is None else base.texture.to_dict(),
        "seconds": round(time.perf_counter() - start, 1),
    }
    write_likelihoods(replace(base, texture=gamma, provenance=provenance), args.out)
    print(
        f"texture per camera, along estimated trajectories: k={gamma.k:.3f} theta={gamma.theta:.4f} "
        f"(mean {gamma.mean:.3f}, n={gamma.n}, {person_frames} person-frames) -> {args.out}"
    )
    if base.texture is not None:
        print(f"  before: k={base.texture.k:.3f} theta={base.texture.theta:.4f} (mean {base.texture.mean:.3f})")
    return 0


def _thresholds_command(args: argparse.Namespace) -> str:
    parts = ["posetrellis", "fit", "thresholds", "--library", args.library]
    for d in args.data:
        parts += ["--data", d]
    parts += ["--out", args.out]
    if args.frames:
        parts += ["--frames", str(args.frames)]
    parts += ["--stride", str(args.stride), "--hold-out-every", str(args.hold_out_every)]
    parts += ["--min-views", str(args.min_views)]
    if args.allow_unlabelled:
        parts.append("--allow-unlabelled")
    return shlex.join(parts)


def _validation_line(name: str, v: dict[str, Any]) -> str:
    err = v.get("pose_error_m")
    return (
        f"{name}: true exemplar among the 300 {v['true_leaf_recall']:.3f}, best pose of the 300 "
        f"{'-' if err is None else f'{100 * err:.1f}'} cm (within 10 cm {v['pose_within_10cm']:.3f}), "
        f"{v['mean_nodes_visited']:.0f} nodes visited"
    )


def _fit_thresholds(args: argparse.Namespace) -> int:

    from services.hypotheses import load_library
    from services.hypotheses.training import pose_index
    from services.io.library import read_arrays, read_header, rehashed, save_library
    from services.pipeline.config import PipelineConfig
    from services.pipeline.thresholds import (
        SceneSamples,
        collect_scene_samples,
        fit_scene_thresholds,
        refitted_header,
        split_sequences,
    )

    if args.stride < 1 or (args.frames is not None and args.frames < 1):
        raise CliError("--stride and --frames must be at least 1")
    if args.hold_out_every < 0 or args.hold_out_every == 1:
        raise CliError("--hold-out-every must be 0 (hold out none) or at least 2")
    if Path(args.out).resolve() == Path(args.library).resolve():
        raise CliError("--out must differ from --library (the library is copied, not changed in place)")
    folders = sequence_folders(args.data)
    for f in folders:
        check_training(f, args.allow_unlabelled)
    try:
        library = load_library(args.library)
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from None
    config = PipelineConfig()
    index = pose_index(library.grid)
    out = SceneSamples()
    start = time.perf_counter()
    for f, progress in _over_frames(folders, args, "fit thresholds"):
        collect_scene_samples(f, library, config, index, out, args.frames, args.stride, progress=progress)
    fit_names, held_names = split_sequences(list(out.samples), args.hold_out_every)
    fit = [s for n in fit_names for s in out.samples[n]]
    held = [s for n in held_names for s in out.samples[n]]
    if not fit:
        raise CliError("no usable views of a true person in the fitting sequences; nothing to train on")
    if args.min_views < 1:
        raise CliError("--min-views must be at least 1")
    _, stats = fit_scene_thresholds(library, fit, held, min_views=args.min_views, index=index)
    provenance = {
        "source": "scenes",
        "command": _thresholds_command(args),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "fit_sequences": fit_names,
        "held_out_sequences": held_names,
        "frames": out.frames,
        "true_person_frames": out.true_person_frames,
        "matched_person_frames": out.matched_person_frames,
        "views": out.views,
        "skipped_views": out.skipped_views,
        "preprocess": config.preprocess.to_dict(),
        "hypotheses": config.hypotheses.to_dict(),
        "seconds": round(time.perf_counter() - start, 1),
    }
    header = read_header(args.library)
    arrays = read_arrays(args.library, header)
    new_header = rehashed(refitted_header(header, stats, provenance), arrays)
    save_library(args.out, new_header, arrays)
    print(
        f"library {new_header['content_hash'][:16]} (was {header['content_hash'][:16]}): "
        f"trained on {len(fit)} views of {len(fit_names)} sequences, {len(held)} views of {len(held_names)} held "
        f"out ({out.matched_person_frames} of {out.true_person_frames} true person-frames detected) in "
        f"{provenance['seconds']} s -> {args.out}"
    )
    for st in stats:
        thr = ", ".join(f"{t:.2f}" for t in st["thresholds_px"][:-1])
        prev = ", ".join(f"{t:.2f}" for t in st["previous_thresholds_px"][:-1])
        n = st.get("training", {}).get("n", 0)
        kept = st.get("training", {}).get("kept_previous")
        change = f"kept at {prev} px: {kept}" if kept else f"thresholds {prev} -> {thr} px"
        print(f"  elevation {st['elevation_deg']:g} deg: {n} views; {change}")
        if "validation" in st:
            v = st["validation"]
            print(f"    held out, {v['before']['n']} views, " + _validation_line("before", v["before"]))
            print("    " + " " * len(f"held out, {v['before']['n']} views, ") + _validation_line("after", v["after"]))
    return 0


def _motion_command(args: argparse.Namespace) -> str:
    parts = ["posetrellis", "fit", "motion", "--data", args.data, "--fps", f"{args.fps:g}", "--out", args.out]
    parts += ["--rates", args.rates]  # the rates used, also when they were the default
    for c in args.clip or []:
        parts += ["--clip", c]
    return shlex.join(parts)


def _fit_motion(args: argparse.Namespace) -> int:
    from services.io.motion_model import write_motion_model
    from services.temporal.motion import GROUP_NAMES, GROUPS
    from services.temporal.training import DEFAULT_RATES, fit_training_motion_model

    if args.rates is None:
        args.rates = ",".join(f"{r:g}" for r in DEFAULT_RATES)
    try:
        rates = [float(r) for r in args.rates.split(",") if r.strip()]
    except ValueError:
        raise CliError(f"--rates must be comma-separated frame rates, got {args.rates!r}") from None
    start = time.perf_counter()
    model = fit_training_motion_model(
        args.data, args.fps, rates, clips=args.clip, provenance={"command": _motion_command(args)}
    )
    write_motion_model(model, args.out)
    prov = model.provenance
    print(
        f"fitted on {len(prov['clips'])} training clips, {prov['frames']} frames ({prov['changes']} changes) "
        f"at {model.fps:g} fps in {time.perf_counter() - start:.1f} s -> {args.out}"
    )
    for g, stds in model.summary().items():
        unit = "cm" if g == "root" else "deg"
        values = [v * 100 for v in stds] if g == "root" else stds
        named = ", ".join(f"{n} {v:.2f}" for n, v in zip(GROUP_NAMES[g], values, strict=True))
        print(f"  {g} std per frame ({unit}): {named}; frame-rate exponent {model.exponents[g]:.2f}")
    h, v = model.root_process_std
    print(f"  root Kalman process noise: {h:.3f} horizontal, {v:.3f} vertical m s^-1.5")
    for noise, c in (prov.get("kalman_check") or {}).get("by_measurement_std_m", {}).items():
        print(
            f"    one frame ahead, measured with {float(noise) * 100:g} cm noise: rms error "
            f"{c['rms_error_h_cm']:.2f} / {c['rms_error_v_cm']:.2f} cm (horizontal / vertical), predicted std "
            f"{c['predicted_std_h_cm']:.2f} / {c['predicted_std_v_cm']:.2f} cm, {c['within_95']:.3f} within the "
            f"95 % ellipsoid"
        )
    study = prov.get("fps_study") or {}
    if study:
        print(f"  frame-rate law over {', '.join(f'{r:g}' for r in study['fps'])} fps (max relative std error):")
        for g in GROUPS:
            e = study["groups"][g]["max_relative_error"]
            print(
                f"    {g}: fitted {e['fitted']:.3f}, random walk (alpha 1) {e['random_walk']:.3f}, "
                f"constant velocity (alpha 2) {e['constant_velocity']:.3f}"
            )
    return 0


def _fit_occupancy(args: argparse.Namespace) -> int:
    from services.bench.pruning import fit_document
    from services.hypotheses.library import preset
    from services.hypotheses.pruning import LEARNED
    from services.io.files import write_json

    if args.min_frames < 1 or args.margin < 0:
        raise CliError("--min-frames must be at least 1 and --margin at least 0")
    params = preset(args.preset)
    rules = [r for r in params.pruning if r != LEARNED]
    start = time.perf_counter()
    try:
        doc = fit_document(args.data, params, rules, args.margin, args.min_frames)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    doc["command"] = shlex.join(
        [
            *("posetrellis", "fit", "occupancy", "--data", args.data, "--preset", args.preset),
            *("--min-frames", str(args.min_frames), "--margin", str(args.margin), "--out", args.out),
        ]
    )
    write_json(args.out, doc)
    occ = doc["occupancy"]
    print(
        f"fitted on {len(doc['clips'])} training clips, {doc['frames']} frames in {time.perf_counter() - start:.1f} s: "
        f"keeps {len(occ['arm'])} of {occ['sizes']['arm']} arm states, {len(occ['tilt'])} of {occ['sizes']['tilt']} "
        f"torso tilts, {len(occ['head'])} of {occ['sizes']['head']} head states -> {args.out}"
    )
    return 0
