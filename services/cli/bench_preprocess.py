"""``posetrellis bench preprocess``: people detection, root error, mask IoU and speed of pre-processing.

The procedure and what it measures: :mod:`services.bench.preprocess`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    """Add the ``preprocess`` benchmark to the ``bench`` sub-commands."""
    p = bsub.add_parser(
        "preprocess",
        help="pre-processing: people found, root error, mask IoU, ms per triplet",
        description=(
            "Run background subtraction, volume carving and people detection (paper section 3.3) on every "
            "sequence of --data and print person detection rate and false positives, root error (cm) against "
            "groundtruth.json, foreground mask IoU against masks/, and milliseconds per triplet on one core. "
            "--data may also be a Pose2Sim project folder; its TRC (if any) is the reference for the position."
        ),
    )
    p.add_argument(
        "--data", required=True, metavar="DIR", help="a sequence, a folder of sequences, or a Pose2Sim project"
    )
    p.add_argument("--config", metavar="FILE", help="a PreprocessConfig as JSON (PreprocessConfig.to_dict)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one PreprocessConfig parameter (VALUE is JSON, else a string); repeatable",
    )
    p.add_argument("--frames", type=int, metavar="N", help="only the first N frames of each sequence")
    p.add_argument(
        "--match-radius", type=float, default=0.5, metavar="M", help="detection gate in metres (default 0.5)"
    )
    p.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1: one core)")
    p.add_argument(
        "--pose2sim-background",
        choices=("none", "extrinsics"),
        default="none",
        help="Pose2Sim projects: seed the background models with the extrinsic calibration photos "
        "(calibration/extrinsics/<cam>_ext.*, fitted to the video size) instead of the sequence median",
    )
    p.add_argument("--json", metavar="FILE", help="also write the figures (and the configuration) to FILE as JSON")
    p.set_defaults(handler=_bench_preprocess)


def _config(args: argparse.Namespace) -> Any:
    from services.preprocess import PreprocessConfig

    base: dict[str, Any] = {}
    if args.config:
        from services.io.files import read_json

        base = read_json(args.config)
        if not isinstance(base, dict):
            raise CliError(f"--config {args.config}: expected a JSON object of PreprocessConfig parameters")
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CliError(f"--set {item!r}: expected KEY=VALUE")
        try:
            base[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            base[key.strip()] = value
    return PreprocessConfig.from_dict(base)


def _bench_preprocess(args: argparse.Namespace) -> int:
    from services.bench.preprocess import bench_preprocess, discover

    if args.frames is not None and args.frames < 1:
        raise CliError(f"--frames must be at least 1, got {args.frames}")
    if not args.match_radius > 0:
        raise CliError(f"--match-radius must be positive, got {args.match_radius}")
    if args.threads < 1:
        raise CliError(f"--threads must be at least 1, got {args.threads}")
    config = _config(args)
    try:
        paths = discover(args.data)
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(f"--data {args.data}: {exc}") from None
    report = bench_preprocess(
        paths,
        config,
        frames=args.frames,
        match_radius=args.match_radius,
        threads=args.threads,
        pose2sim_background=args.pose2sim_background,
        data=args.data,
    )
    return emit(report, args.json)
