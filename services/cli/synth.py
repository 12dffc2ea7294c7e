"""``posetrellis synth``: render benchmark sequences of real (or procedural) motion with ground truth."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from services.cli.errors import CliError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "synth",
        help="render benchmark sequences (multi-camera, with ground truth) from motion capture or procedural motion",
        description=(
            "Render sequences in the posetrellis sequence format: detailed actors (not the estimation model) "
            "performing retargeted motion capture or procedural motion, in front of real footage, with background "
            "people, a passing train, illumination changes, lens distortion, sensor noise and JPEG compression; "
            "with groundtruth.json, groundtruth_angles.json and masks/. Presets: smoke (one 2 s procedural "
            "sequence), station12 (12 sequences of about 10 s from the benchmark clips), train (the training "
            "clips). Each sequence is written to its own folder under --out, through a temporary sibling folder."
        ),
    )
    p.add_argument("--preset", required=True, metavar="NAME", help="smoke, station12 or train")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the sequences into")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0); same preset and seed, same output")
    p.add_argument("--rig", metavar="FILE", help="calibration.json-format rig replacing the preset's cameras")
    p.add_argument(
        "--mocap", metavar="DIR", help="replace the preset's clips by the .bvh/.amc files in DIR (one sequence each)"
    )
    p.add_argument("--seconds", type=float, metavar="S", help="cap each sequence's length at S seconds")
    p.add_argument("--people", type=int, default=1, metavar="N", help="people of interest per scene (default 1)")
    p.add_argument("--empty-frames", type=int, default=0, metavar="N", help="empty-scene frames per camera (default 0)")
    p.add_argument(
        "--data",
        metavar="DIR",
        help="real data folder (default: $POSETRELLIS_DATA, else ../shared/data beside the repo)",
    )
    p.add_argument(
        "--kind",
        metavar="KIND",
        help=(
            "capture (the default for station12, train and --mocap: the captured skeleton drives the actors "
            "and is the ground truth, cast shadows, walkers crossing in front of people) or model (the earlier "
            "scenes: the 13-DOF model drives the actors, contact shadows; smoke's default)"
        ),
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_synth)


def _terminate(signum: int, _frame: Any) -> None:
    # a polite kill ends like Ctrl-C, so that the half-written sequence folder is removed
    raise KeyboardInterrupt


def _synth(args: argparse.Namespace) -> int:
    import signal

    from services.io.calibration import read_calibration
    from services.scene.synth import KINDS, PRESETS, SynthOptions, plan_sequences, resolve_data_dir, write_sequences

    if args.preset not in PRESETS:
        raise CliError(f"unknown preset {args.preset!r}; presets are {', '.join(PRESETS)}")
    if args.kind is not None and args.kind not in KINDS:
        raise CliError(f"unknown --kind {args.kind!r}; kinds are {', '.join(KINDS)}")
    rig = None
    if args.rig:
        if not Path(args.rig).is_file():
            raise CliError(f"--rig {args.rig}: no such file")
        rig = read_calibration(args.rig, require_fps=False)
    mocap = Path(args.mocap) if args.mocap else None
    if mocap is not None and not mocap.is_dir():
        raise CliError(f"--mocap {mocap}: no such folder")
    options = SynthOptions(
        preset=args.preset,
        seed=args.seed,
        rig=rig,
        mocap_dir=mocap,
        seconds=args.seconds,
        people=args.people,
        data_dir=resolve_data_dir(args.data),
        empty_frames=args.empty_frames,
        kind=args.kind,
    )
    plans = plan_sequences(options)
    signal.signal(signal.SIGTERM, _terminate)
    total = sum(p.n_frames + options.empty_frames for p in plans)
    from tqdm import tqdm

    started = time.perf_counter()
    with tqdm(total=total, unit="frame", desc=f"synth {args.preset}", disable=args.quiet, file=sys.stderr) as bar:
        written = write_sequences(options, args.out, progress=bar.update, plans=plans)
    elapsed = time.perf_counter() - started
    n_frames = sum(p.n_frames for p in plans)
    n_cams = len(options.rig) if options.rig is not None else 3
    print(
        f"wrote {len(written)} sequence(s), {n_frames} frames x {n_cams} cameras to {args.out} "
        f"in {elapsed:.1f} s ({n_frames / max(elapsed, 1e-9):.2f} frames/s)"
    )
    for w in written:
        print(f"  {w}")
    return 0
