"""Single-frame recovery after multi-view verification, detections only (``posetrellis bench verify``).

Per person-frame of the data (pre-processing, hypothesis generation and verification exactly as the
pipeline's ``single`` runs them; detections matched to the truth by
:func:`services.pipeline.evaluate.match_people`):

* the top-1 error (Eq. 8, cm) before verification (the best single-view matching score), after
  exhaustive verification, and after clustered verification (the pipeline's answer);
* the best-of-top-10 error after verification, and the best candidate in the verified set (the oracle);
* verifications per second on one core (hypotheses rendered and measured in all views per CPU second
  of this process) and the clustering speed-up (hypotheses evaluated exhaustively over those
  evaluated with clustering), with the clustered answer's agreement with the exhaustive one.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.bench.report import BenchReport


def bench_verify(
    paths: Sequence[Path],
    library: str | os.PathLike[str],
    *,
    likelihoods: str | os.PathLike[str] | None = None,
    frames: int = 30,
    stride: int = 3,
    overrides: Mapping[str, Any] | None = None,
    progress: bool = True,
    data: str | os.PathLike[str] | None = None,
) -> BenchReport:
    """Verify the candidates of every ``stride``-th of the first ``frames`` frames of each sequence.

    Parameters
    ----------
    paths : sequence of Path
        Sequences with ``groundtruth.json``.
    library : path
        The exemplar library.
    likelihoods : path, optional
        Fitted likelihoods (default: the packaged fit).
    frames, stride : int
    overrides : mapping, optional
        VerifyConfig parameters over the pipeline's defaults (and the fit's ``expand_margin``).
    progress : bool
        Show a progress bar on stderr (where it is a terminal).
    data : str or path, optional
        What the user named (printed; default the first path).

    Returns
    -------
    BenchReport
        ``document``: ``summary``, ``rows`` (one per person-frame), ``verify`` (the configuration), ``library``.
    """
    from dataclasses import replace

    from tqdm import tqdm

    from services.body.model import forward_kinematics, joint_distance
    from services.hypotheses import generate_candidates, load_library
    from services.io.likelihoods import read_likelihoods
    from services.io.sequence import open_sequence
    from services.pipeline.config import LibraryRef, job_config
    from services.pipeline.evaluate import match_people
    from services.pipeline.frames import sequence_frames
    from services.verify import Measurer, observe, verify

    if frames < 1 or stride < 1:
        raise ValueError("frames and stride must be at least 1")
    lib = load_library(library)
    fit = read_likelihoods(likelihoods) if likelihoods else read_likelihoods()
    # the job's configuration, built as every job's is (the fit's clustering threshold unless overridden)
    config = job_config(
        "single",
        {"verify": dict(overrides or {})},
        library=LibraryRef(str(library), lib.content_hash),
        likelihoods=fit,
    )
    vconf = config.verify
    exhaustive = replace(vconf, cluster=False)
    measurer = Measurer(vconf)
    rows: list[dict[str, Any]] = []
    cpu = {"clustered": 0.0, "exhaustive": 0.0}
    evaluated = {"clustered": 0, "exhaustive": 0}
    bar = tqdm(
        total=len(paths) * frames,
        desc="bench verify",
        unit="frame",
        file=sys.stderr,
        disable=None if progress else True,
    )
    for path in paths:
        with open_sequence(path) as seq:
            if seq.groundtruth is None:
                raise ValueError(f"{path}: no groundtruth.json")
            indices = list(seq.indices[:frames])
            keep = {i for i in indices if (i - indices[0]) % stride == 0}
            for frame in sequence_frames(seq, config.preprocess, indices, keep=keep, progress=bar.update):
                fp, truth = frame.preprocess, frame.truth or {}
                tids = sorted(truth)
                roots = np.array([p.position for p in fp.people]).reshape(-1, 3)
                troots = np.array([truth[t][0] for t in tids]).reshape(-1, 3)
                matched = dict(match_people(roots, troots))
                cands = generate_candidates(fp, seq.rig, lib, config.hypotheses)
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
                        out[name] = verify(obs, c.poses[:m], c.roots[:m], fit, vc, measurer)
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
        raise ValueError("no person-frame had both a detection matched to the truth and candidates")
    summary = summarize_rows(rows, cpu, evaluated)
    label = os.fspath(data if data is not None else paths[0])
    lines = table_lines(summary, lib.id, len(rows), len(paths), label, vconf.to_dict())
    document = {"summary": summary, "rows": rows, "verify": vconf.to_dict(), "library": lib.content_hash}
    return BenchReport(tuple(lines), document)


def summarize_rows(rows: list[dict[str, Any]], cpu: dict[str, float], evaluated: dict[str, int]) -> dict[str, Any]:
    """Means per sequence and over all person-frames, verification speed and the clustering speed-up."""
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


def table_lines(
    summary: Mapping[str, Any], library_id: str, n_rows: int, n_sequences: int, data: str, verify: Mapping[str, Any]
) -> list[str]:
    """The printed table: errors per sequence and over all, then verification speed and clustering."""
    out = [f"bench verify: library {library_id}, {n_rows} person-frames of {n_sequences} sequence(s) ({data})"]
    out.append(f"  verify config: {json.dumps(verify)}")
    out.append(
        f"  {'sequence':<16} {'n':>4} {'match top1':>10} {'exh. top1':>10} "
        f"{'top1':>7} {'top10':>7} {'oracle':>7} {'agree':>6}"
    )
    for name, s in summary["sequences"].items():
        out.append(
            f"  {name:<16} {s['n']:>4} {s['matching_top1_cm']:>10.1f} {s['exhaustive_top1_cm']:>10.1f} "
            f"{s['top1_cm']:>7.1f} {s['top10_cm']:>7.1f} {s['oracle_cm']:>7.1f} {s['agreement']:>6.2f}"
        )
    a = summary["all"]
    out.append(
        f"  {'all':<16} {a['n']:>4} {a['matching_top1_cm']:>10.1f} {a['exhaustive_top1_cm']:>10.1f} "
        f"{a['top1_cm']:>7.1f} {a['top10_cm']:>7.1f} {a['oracle_cm']:>7.1f} {a['agreement']:>6.2f}"
    )
    out.append(
        f"  verifications per CPU second: {summary['verifications_per_s']:.0f} "
        f"(exhaustive, {summary['observations']:.1f} "
        f"views each); clustering evaluates {summary['evaluated_clustered']:.0f} of {summary['hypotheses']:.0f} "
        f"hypotheses per person-frame: speed-up {summary['speedup']:.2f}x in evaluations, "
        f"{summary['cpu_speedup']:.2f}x in CPU time, top-1 {a['top1_cm'] - a['exhaustive_top1_cm']:+.1f} cm"
    )
    return out
