"""``posetrellis bench table``: the paper's Table 1 and Figure 5 through the job pipeline.

The procedure: :mod:`services.bench.table`.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from typing import Any

from services.cli.errors import CliError
from services.cli.options import sequence_paths


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "table",
        help="Table 1: every configuration on every sequence as one submission; table.json, table.md, Figure 5",
        description=(
            "Run each configuration on every sequence of --data as one batch benchmark submission (the API's "
            "POST /submissions path; the jobs run in parallel on a local worker pool unless --workers 0), with a "
            "progress bar per configuration, and write into --out: table.json and table.md (per sequence and "
            "overall: mean, std, median and 90th percentile of the Eq. 8 error in cm, the fraction under 10 cm, "
            "misses and false answers, seconds per triplet overall and per stage, the worker processes' peak "
            "memory, the library, every parameter, the commit and the machine) and figure5-<sequence>.png. A "
            "configuration the pipeline refuses today is a row saying 'not available' and why."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="a sequence or a folder of sequences with ground truth")
    p.add_argument(
        "--configs",
        default="single,s-det,s-det-pred,st-det-pred,papf",
        help="comma-separated configurations, the rows in order (default: Table 1's five)",
    )
    p.add_argument("--library", metavar="DIR", help="exemplar library (every configuration but people-only needs it)")
    p.add_argument("--likelihoods", metavar="FILE", help="fitted verification likelihoods (default the packaged fit)")
    p.add_argument("--motion", metavar="FILE", help="fitted motion model (default the packaged fit)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for table.json, table.md and the figures")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes (0: running ones)")
    p.add_argument("--chunk-size", type=int, default=None, help="frames per per-frame task (default 25)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    p.add_argument("--name", default="bench table", help="the submission's name")
    p.set_defaults(handler=_table)

    r = bsub.add_parser(
        "reference",
        help="a result against another system's 3D markers (Pose2Sim's TRC): per-joint median and p90 distances",
        description=(
            "Compare a result document with Pose2Sim's markerless 3D output (another system's estimate, not ground "
            "truth): per joint (head, shoulders, elbows, wrists) the median and 90th-percentile distance in cm, "
            "frames answered and missed. The TRC is read with Pose2Sim's y-up axes converted to the calibration's "
            "z-up frame; the marker mapping is in services/bench/reference.py."
        ),
    )
    r.add_argument("result", metavar="RESULT.json", help="a result document of the sequence")
    r.add_argument(
        "--trc",
        metavar="FILE",
        help="Pose2Sim's TRC (default: the one in the sequence's reference/, as import pose2sim writes it)",
    )
    r.add_argument("--sequence", metavar="SEQ", help="the sequence (for its reference/ TRC)")
    r.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    r.set_defaults(handler=_reference)


def _reference(args: argparse.Namespace) -> int:
    from pathlib import Path

    from services.bench.reference import reference_distances
    from services.io.files import read_json, write_json
    from services.io.trc import read_trc

    if args.trc is None:
        if args.sequence is None:
            raise CliError("give --trc FILE or --sequence SEQ (with a reference/*.trc)")
        found = sorted((Path(args.sequence) / "reference").glob("*.trc"))
        if not found:
            raise CliError(f"{args.sequence}: no reference/*.trc; give --trc FILE")
        args.trc = str(found[0])
    doc = read_json(args.result)
    if not isinstance(doc, dict):
        raise CliError(f"{args.result}: not a result document")
    out = reference_distances(doc, read_trc(args.trc, z_up=True))
    out["result"], out["trc"] = args.result, args.trc
    print(f"{'joint':<12} {'median cm':>10} {'p90 cm':>8} {'n':>5}")
    for name, v in out["joints"].items():
        med = "n/a" if v["median_cm"] is None else f"{v['median_cm']:.1f}"
        p90 = "n/a" if v["p90_cm"] is None else f"{v['p90_cm']:.1f}"
        print(f"{name:<12} {med:>10} {p90:>8} {v['n']:>5}")
    print(
        f"{out['answered']} of {out['frames']} frames answered near the reference, {out['missed']} missed, "
        f"{out['other_answers']} other answers (people elsewhere)"
    )
    if args.json:
        write_json(args.json, out)
    return 0


def _table(args: argparse.Namespace) -> int:
    from services.bench.table import TABLE_CONFIGS, run_table, write_table
    from services.cli.jobs import start_local_workers, stop_local_workers, wait_ready
    from services.jobs.configure import resolve_config
    from services.jobs.queue import client
    from services.persistence.schema import upgrade_database
    from services.settings import get_settings

    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in TABLE_CONFIGS]
    if not configs or unknown:
        raise CliError(f"--configs must name some of {', '.join(TABLE_CONFIGS)}, got {args.configs!r}")
    if args.workers < 0:
        raise CliError(f"--workers must be 0 or more, got {args.workers}")
    paths = sequence_paths(args.data)

    def resolve(name: str) -> Any:
        return resolve_config(
            name,
            seed=args.seed,
            chunk_size=args.chunk_size,
            library=args.library,
            likelihoods=args.likelihoods,
            motion=args.motion,
        )

    settings = get_settings()
    settings.ensure_home()
    upgrade_database(settings.database_url)
    app = client(settings)
    library = None if args.library is None else os.path.abspath(args.library)
    proc, log = start_local_workers(settings, args.workers, library) if args.workers > 0 else (None, None)
    try:
        if proc is not None and log is not None:
            wait_ready(proc, log)
        run = run_table(
            settings,
            app,
            [str(p) for p in paths],
            configs,
            resolve,
            name=args.name,
            timeout=args.timeout,
            pool_pid=None if proc is None else proc.pid,
            command="posetrellis " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
        )
    finally:
        if proc is not None:
            stop_local_workers(proc)
    files = write_table(run, args.out)
    for r in run.document["rows"]:
        if r["status"] != "done":
            print(f"{r['config']:<12} {r['sequence']:<16} {r['reason']}")
            continue
        print(
            f"{r['config']:<12} {r['sequence']:<16} mean {r['mean_cm']:.1f} cm (std {r['std_cm']:.1f}), "
            f"answered {r['answered']} of {r['person_frames_truth']}, {r['missed']} missed, "
            f"{r['false_answers']} false, {r['seconds_per_triplet']:.2f} s per triplet"
            if r["mean_cm"] is not None and r["person_frames_truth"] is not None
            else f"{r['config']:<12} {r['sequence']:<16} no evaluated person-frames "
            f"({r['seconds_per_triplet']:.2f} s per triplet)"
        )
    print(f"written: {', '.join(str(f) for f in files)}")
    return 0
