"""``posetrellis bench evidence``: what keeping stage 1's image evidence for the later stages costs.

The procedure and what it measures: :mod:`services.bench.evidence`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from services.cli.errors import CliError
from services.cli.options import sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "evidence",
        help="stored bytes per person-frame and encode/decode milliseconds of stage 1's records and evidence",
        description=(
            "Run stage 1 (pre-processing, hypothesis generation, verification) on sequences and print what its "
            "records cost in storage per person-frame (JSON payload, binary arrays, colours, edges and masks) and "
            "in milliseconds per frame to encode, decode and turn back into verification's observations, beside "
            "the milliseconds of pre-processing a frame (what the trajectory stage would pay to recompute)."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="a sequence or a folder of sequences")
    p.add_argument("--library", required=True, metavar="DIR", help="exemplar library")
    p.add_argument("--frames", type=int, default=20, help="frames per sequence (from the first; default 20)")
    p.add_argument("--chunk-size", type=int, default=None, help="frames per chunk (default 25)")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from services.bench.evidence import bench_evidence
    from services.jobs.configure import resolve_config

    if args.frames < 1:
        raise CliError(f"--frames must be at least 1, got {args.frames}")
    paths = sequence_paths(args.data)
    config = resolve_config("single", chunk_size=args.chunk_size, library=args.library)
    bar = tqdm(
        total=len(paths) * args.frames,
        desc="bench evidence",
        unit="frame",
        file=sys.stderr,
        disable=True if args.no_progress else None,
    )
    try:
        report = bench_evidence(paths, config, args.frames, progress=bar.update)
    finally:
        bar.close()
    return emit(report, args.json)
