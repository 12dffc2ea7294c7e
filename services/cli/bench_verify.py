"""``posetrellis bench verify``: single-frame recovery after multi-view verification (detections only).

Per person-frame of the data (pre-processing, hypothesis generation and verification exactly as the
pipeline's ``s-det`` runs them):

* the top-1 error (Eq. 8, cm) before verification (the best single-view matching score), after
  exhaustive verification, and after clustered verification (the pipeline's answer);
* the best-of-top-10 error after verification, and the best candidate in the verified set (the oracle);
* verifications per second on one core (hypotheses rendered and measured in all views per CPU second
  of this process) and the clustering speed-up (hypotheses evaluated exhaustively over those
  evaluated with clustering), with the clustered answer's agreement with the exhaustive one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "verify",
        help="verification: top-1 and best-of-top-10 errors, verifications per second, clustering speed-up",
        description=(
            "Run pre-processing, hypothesis generation and multi-view verification (detections only) on sequences "
            "with ground truth and print the single-frame top-1 error before and after verification, the "
            "best-of-top-10 error, verifications per second on one core and the hypothesis-clustering speed-up "
            "and what it costs."
        ),
    )
    p.add_argument(
        "--data", required=True, metavar="DIR", help="a sequence or a folder of sequences with groundtruth.json"
    )
    p.add_argument("--library", required=True, metavar="DIR", help="exemplar library")
    p.add_argument("--likelihoods", metavar="FILE", help="fitted likelihoods (default: the packaged fit)")
    p.add_argument("--frames", type=int, default=30, help="frames per sequence (from the first; default 30)")
    p.add_argument("--stride", type=int, default=3, help="evaluate every STRIDE-th of them (default 3)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one VerifyConfig parameter (VALUE is JSON, else a string); repeatable",
    )
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_bench)


def _verify_config(items: list[str], base: Any) -> Any:
    from services.verify import VerifyConfig

    return VerifyConfig.from_dict(parse_sets(items, base.to_dict()))


def _bench(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from services.body.model import forward_kinematics, joint_distance
    from services.hypotheses import generate_candidates, load_library
    from services.io.likelihoods import read_likelihoods
    from services.io.sequence import open_sequence
    from services.pipeline.config import PipelineConfig, job_chunks
    from services.pipeline.evaluate import match_people
    from services.pipeline.run import sequence_backgrounds
    from services.preprocess import preprocess_chunk
    from services.verify import Measurer, observe, verify

    if args.frames < 1 or args.stride < 1:
        raise CliError("--frames and --stride must be at least 1")
    library = load_library(args.library)
    likelihoods = read_likelihoods(args.likelihoods) if args.likelihoods else read_likelihoods()
    base = PipelineConfig(library=str(args.library), library_hash=library.content_hash, likelihoods=likelihoods)
    vconf = _verify_config(
        args.set,
        base.verify
        if likelihoods.expand_margin is None
        else replace(base.verify, expand_margin=likelihoods.expand_margin),
    )
    config = replace(base, verify=vconf)
    exhaustive = replace(vconf, cluster=False)
    measurer = Measurer(vconf)
    seqs = sequence_paths(args.data)
    rows: list[dict[str, Any]] = []
    cpu = {"clustered": 0.0, "exhaustive": 0.0}
    evaluated = {"clustered": 0, "exhaustive": 0}
    bar = tqdm(
        total=len(seqs) * args.frames,
        desc="bench verify",
        unit="frame",
        file=sys.stderr,
        disable=True if args.no_progress else None,
    )
    for path in seqs:
        with open_sequence(path) as seq:
            if seq.groundtruth is None:
                raise CliError(f"{path}: no groundtruth.json")
            indices = list(seq.indices[: args.frames])
            backgrounds = sequence_backgrounds(seq)
            for chunk in job_chunks(indices, config):
                frames = preprocess_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config.preprocess, backgrounds)
                for fp in frames:
                    bar.update(1)
                    if (fp.index - indices[0]) % args.stride:
                        continue
                    truth = seq.groundtruth.people(fp.index)
                    tids = sorted(truth)
                    roots = np.array([p.position for p in fp.people]).reshape(-1, 3)
                    troots = np.array([truth[t][0] for t in tids]).reshape(-1, 3)
                    matched = dict(match_people(roots, troots))
                    cands = generate_candidates(fp, seq.rig, library, config.hypotheses)
                    for k, person in enumerate(fp.people):
                        if k not in matched or person.id not in cands or len(cands[person.id]) == 0:
                            continue
                        c = cands[person.id]
                        gt = truth[tids[matched[k]]]
                        obs = observe(fp, person.id, seq.rig, vconf)
                        m = vconf.max_hypotheses
                        out = {}
                        for name, vc in (("clustered", vconf), ("exhaustive", exhaustive)):
                            t0 = time.process_time()
                            out[name] = verify(obs, c.poses[:m], c.roots[:m], likelihoods, vc, measurer)
                            cpu[name] += time.process_time() - t0
                            evaluated[name] += out[name].stats["evaluated"]
                        err_all = joint_distance(forward_kinematics(c.poses[:m], c.roots[:m]), gt) * 100.0
                        ex, cl = out["exhaustive"], out["clustered"]
                        rows.append(
                            {
                                "sequence": Path(path).name,
                                "frame": fp.index,
                                "candidates": len(c),
                                "matching_top1_cm": float(err_all[0]),
                                "exhaustive_top1_cm": float(err_all[ex.index[0]]),
                                "top1_cm": float(err_all[cl.index[0]]),
                                "top10_cm": float(err_all[cl.index[:10]].min()),
                                "oracle_cm": float(err_all.min()),
                                "agree": bool(cl.index[0] == ex.index[0]),
                                "evaluated": cl.stats["evaluated"],
                                "hypotheses": ex.stats["evaluated"],
                                "views": len(obs),
                            }
                        )
    bar.close()
    if not rows:
        raise CliError("no person-frame had both a detection matched to the truth and candidates")
    summary = _summary(rows, cpu, evaluated)
    print(f"bench verify: library {library.id}, {len(rows)} person-frames of {len(seqs)} sequence(s) ({args.data})")
    print(f"  verify config: {json.dumps(vconf.to_dict())}")
    print(
        f"  {'sequence':<16} {'n':>4} {'match top1':>10} {'exh. top1':>10} "
        f"{'top1':>7} {'top10':>7} {'oracle':>7} {'agree':>6}"
    )
    for name, s in summary["sequences"].items():
        print(
            f"  {name:<16} {s['n']:>4} {s['matching_top1_cm']:>10.1f} {s['exhaustive_top1_cm']:>10.1f} "
            f"{s['top1_cm']:>7.1f} {s['top10_cm']:>7.1f} {s['oracle_cm']:>7.1f} {s['agreement']:>6.2f}"
        )
    a = summary["all"]
    print(
        f"  {'all':<16} {a['n']:>4} {a['matching_top1_cm']:>10.1f} {a['exhaustive_top1_cm']:>10.1f} "
        f"{a['top1_cm']:>7.1f} {a['top10_cm']:>7.1f} {a['oracle_cm']:>7.1f} {a['agreement']:>6.2f}"
    )
    print(
        f"  verifications per CPU second: {summary['verifications_per_s']:.0f} "
        f"(exhaustive, {summary['observations']:.1f} "
        f"views each); clustering evaluates {summary['evaluated_clustered']:.0f} of {summary['hypotheses']:.0f} "
        f"hypotheses per person-frame: speed-up {summary['speedup']:.2f}x in evaluations, "
        f"{summary['cpu_speedup']:.2f}x in CPU time, top-1 {a['top1_cm'] - a['exhaustive_top1_cm']:+.1f} cm"
    )
    if args.json:
        from services.io.files import write_json

        write_json(
            args.json, {"summary": summary, "rows": rows, "verify": vconf.to_dict(), "library": library.content_hash}
        )
    return 0


def _summary(rows: list[dict[str, Any]], cpu: dict[str, float], evaluated: dict[str, int]) -> dict[str, Any]:
    keys = ("matching_top1_cm", "exhaustive_top1_cm", "top1_cm", "top10_cm", "oracle_cm")

    def agg(rs: list[dict[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {k: float(np.mean([r[k] for r in rs])) for k in keys}
        out["n"] = len(rs)
        out["agreement"] = float(np.mean([r["agree"] for r in rs]))
        out["top1_within_10cm"] = float(np.mean([r["top1_cm"] <= 10 for r in rs]))
        return out

    seqs: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        seqs.setdefault(r["sequence"], []).append(r)
    return {
        "all": agg(rows),
        "sequences": {k: agg(v) for k, v in seqs.items()},
        "verifications_per_s": evaluated["exhaustive"] / max(cpu["exhaustive"], 1e-9),
        "observations": float(np.mean([r["views"] for r in rows])),
        "hypotheses": float(np.mean([r["hypotheses"] for r in rows])),
        "evaluated_clustered": float(np.mean([r["evaluated"] for r in rows])),
        "speedup": evaluated["exhaustive"] / max(evaluated["clustered"], 1),
        "cpu_speedup": cpu["exhaustive"] / max(cpu["clustered"], 1e-9),
        "cpu_seconds": cpu,
    }
