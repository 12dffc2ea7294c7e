"""``posetrellis bench hypotheses``: candidate recall, errors, work and speed of hypothesis generation.

The procedure and what it measures: :mod:`services.bench.hypotheses`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths
from services.cli.report import emit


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


def _config(args: argparse.Namespace) -> Any:
    from services.hypotheses import HypothesisConfig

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


def _bench(args: argparse.Namespace) -> int:
    from services.bench.hypotheses import bench_hypotheses

    if (args.data is None) == (args.synthetic is None):
        raise CliError("give either --data DIR or --synthetic N")
    if args.frames < 1 or args.stride < 1 or (args.synthetic is not None and args.synthetic < 1):
        raise CliError("--frames, --stride and --synthetic must be positive")
    config = _config(args)
    report = bench_hypotheses(
        args.library,
        config,
        data=sequence_paths(args.data) if args.data is not None else None,
        synthetic=args.synthetic,
        rois=args.rois,
        frames=args.frames,
        stride=args.stride,
        root_noise=args.root_noise,
        seed=args.seed,
    )
    return emit(report, args.json)
