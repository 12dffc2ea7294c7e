"""``posetrellis bench temporal``: ``single``, ``s-det`` and ``s-det-pred`` side by side on whole sequences.

Each sequence goes through stage 1 once (pre-processing, hypothesis generation, verification of every
candidate kept, as the temporal configurations run it); then each configuration's stage 2 runs on the
same observations. Per configuration the on-line and the smoothed errors (Eq. 8) over the answered
person-frames, the misses and false answers, and the seconds per triplet (stage 1's share plus the
configuration's stage 2, CPU time of this process) are reported; per sequence, the same split by
sequence. Variants (``--sweep KEY=V1,V2``) add rows of a temporal configuration with one parameter
changed: choose parameters with it on training sequences only (the rows say which kind of data
they come from).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from services.bench.report import BenchReport


def data_kind(path: Path) -> str:
    """``benchmark`` when the sequence was made from a benchmark clip of the split file, ``train`` when only
    from training clips, ``procedural`` when from no clip, ``unlabelled`` without synth.json."""
    from services.scene.synth import read_split

    f = path / "synth.json"
    if not f.is_file():
        return "unlabelled"
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "unlabelled"
    split = read_split()
    used = {c for person in doc.get("people", []) for c in person.get("clips", [])}
    if all(c.startswith("procedural") for c in used):
        return "procedural"
    if used & {Path(c).name for c in split["benchmark"]}:
        return "benchmark"
    return "train"


def bench_temporal(
    paths: Sequence[Path],
    library: str | os.PathLike[str],
    *,
    configs: Sequence[str] = ("single", "s-det", "s-det-pred"),
    temporal: Mapping[str, Any] | None = None,
    sweep: Mapping[str, Sequence[Any]] | None = None,
    frames: int | None = None,
    progress: bool = True,
    data: str | os.PathLike[str] | None = None,
    likelihoods: str | os.PathLike[str] | None = None,
) -> BenchReport:
    """Run stage 1 once per sequence and each configuration's stage 2 on its observations.

    Parameters
    ----------
    paths : sequence of Path
        Sequences with ground truth.
    library : path
        The exemplar library.
    configs : sequence of str
        Configurations to compare (``single``, ``s-det``, ``s-det-pred``).
    temporal : mapping, optional
        ``TemporalConfig`` overrides for the temporal configurations.
    sweep : mapping of str to sequence, optional
        One extra row per value: ``s-det-pred`` (or the last temporal configuration named) with that
        temporal parameter set.
    frames : int, optional
        Only the first ``frames`` frames of each sequence (default: all of them).
    likelihoods : path, optional
        A likelihoods fit other than the packaged one (``posetrellis fit likelihoods``, ``fit texture``).
    """
    from tqdm import tqdm

    from services.hypotheses import load_library
    from services.io.sequence import open_sequence
    from services.pipeline.config import TEMPORAL_NAMES, LibraryRef, job_chunks, job_config
    from services.pipeline.evaluate import error_statistics, miss_counts
    from services.pipeline.frames import sequence_backgrounds
    from services.pipeline.stages import detect_chunk
    from services.pipeline.temporal import stage_two, with_smoothed

    if not paths:
        raise ValueError("no sequences to run")
    unknown = [c for c in configs if c not in ("single", *TEMPORAL_NAMES)]
    if unknown:
        raise ValueError(f"bench temporal compares single, s-det, s-det-pred and st-det-pred; got {', '.join(unknown)}")
    from services.io.likelihoods import read_likelihoods

    lik = read_likelihoods(likelihoods) if likelihoods is not None else None
    lib = load_library(library)
    ref = LibraryRef(str(library), lib.content_hash)
    over = {"temporal": dict(temporal)} if temporal else None
    variants: list[tuple[str, str, dict[str, Any] | None]] = [(c, c, over if c != "single" else None) for c in configs]
    base = next((c for c in reversed(configs) if c != "single"), "s-det-pred")
    for key, values in (sweep or {}).items():
        for v in values:
            t = {**dict(temporal or {}), key: v}
            variants.append((f"{base} {key}={v}", base, {"temporal": t}))
    detect_config = job_config("s-det", over, library=ref, likelihoods=lik)
    rows: dict[str, list[Any]] = {label: [] for label, _, _ in variants}
    evals: dict[str, list[Any]] = {label: [] for label, _, _ in variants}
    seconds: dict[str, float] = dict.fromkeys(rows, 0.0)
    stage1_seconds = 0.0
    n_frames = 0
    per_sequence = []
    kinds = set()
    for path in paths:
        kinds.add(data_kind(path))
        with open_sequence(path) as seq:
            gt = seq.groundtruth
            if gt is None:
                raise ValueError(f"{path}: no groundtruth.json; bench temporal needs ground truth")
            indices = list(seq.indices)[: frames or None]
            wanted = set(indices)
            backgrounds = sequence_backgrounds(seq)
            t0 = time.process_time()
            observations = []
            chunks = job_chunks(seq.indices, detect_config)
            bar = tqdm(total=len(indices), desc=f"{path.name} stage 1", disable=not progress, leave=False)
            for chunk in chunks:
                chunk = [i for i in chunk if i in wanted]
                if not chunk:
                    continue
                observations.extend(
                    detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, detect_config, backgrounds, lib)
                )
                bar.update(len(chunk))
            bar.close()
            s1 = time.process_time() - t0
            stage1_seconds += s1
            n_frames += len(indices)
            seq_row: dict[str, Any] = {"sequence": path.name, "frames": len(indices), "kind": data_kind(path)}
            for label, name, o in variants:
                config = job_config(name, o, library=ref, likelihoods=lik)
                stage = stage_two(config, seq.rig, gt.people, read_frame=seq.read_frame)
                t1 = time.process_time()
                steps = [stage.step(obs) for obs in observations]
                smoothed = [a for st in steps for a in st.smoothed] + list(stage.finish())
                seconds[label] += time.process_time() - t1
                answers = with_smoothed([a for st in steps for a in st.frame.answers], smoothed)
                ev = [st.frame.evaluation for st in steps if st.frame.evaluation is not None]
                rows[label].extend(answers)
                evals[label].extend(ev)
                on = error_statistics([a.online.error_cm for a in answers])
                seq_row[label] = {"mean_error_cm": on["mean"], **miss_counts(ev)}
            per_sequence.append(seq_row)
    summary: dict[str, dict[str, Any]] = {}
    for label in rows:
        on = error_statistics([a.online.error_cm for a in rows[label]])
        sm = error_statistics([None if a.smoothed is None else a.smoothed.error_cm for a in rows[label]])
        summary[label] = {
            "online": on,
            "smoothed": sm,
            **miss_counts(evals[label]),
            "seconds_per_triplet": (stage1_seconds + seconds[label]) / max(n_frames, 1),
            "stage2_ms_per_frame": 1000.0 * seconds[label] / max(n_frames, 1),
        }
    lines = [
        f"bench temporal: {len(paths)} sequence(s) ({', '.join(sorted(kinds))}) from {data or paths[0]}, "
        f"{n_frames} frames, library {library} ({lib.content_hash[:12]})",
        f"stage 1 (shared by all rows): {stage1_seconds / max(n_frames, 1):.2f} s CPU per triplet",
        "",
        f"{'configuration':34s} {'on-line mean/std/med/p90 cm':>30s} {'smoothed mean/med/p90 cm':>26s} "
        f"{'answered/truth':>15s} {'missed':>7s} {'false':>6s} {'s/triplet':>9s} {'stage 2 ms/frame':>16s}",
    ]

    def f(x: float | None) -> str:
        return "   -" if x is None else f"{x:5.1f}"

    for label, s in summary.items():
        on, sm = s["online"], s["smoothed"]
        lines.append(
            f"{label:34s} {f(on['mean'])} / {f(on['std'])} / {f(on['median'])} / {f(on['p90'])}"
            f"    {f(sm['mean'])} / {f(sm['median'])} / {f(sm['p90'])}"
            f" {str(s['answered']) + '/' + str(s['person_frames_truth']):>15s} {s['missed']:7d} {s['false_answers']:6d}"
            f" {s['seconds_per_triplet']:9.2f} {s['stage2_ms_per_frame']:16.1f}"
        )
    document = {
        "summary": summary,
        "sequences": per_sequence,
        "stage1_seconds_per_triplet": stage1_seconds / max(n_frames, 1),
        "frames": n_frames,
        "library": {"path": str(library), "content_hash": lib.content_hash},
        "data_kinds": sorted(kinds),
        "temporal": dict(temporal or {}),
        "likelihoods": None if likelihoods is None else str(likelihoods),
        "sweep": {k: list(v) for k, v in (sweep or {}).items()},
        "errors": {
            label: {
                "online": [a.online.error_cm for a in rows[label]],
                "smoothed": [None if a.smoothed is None else a.smoothed.error_cm for a in rows[label]],
            }
            for label in rows
        },
        "counts": {label: miss_counts(evals[label]) for label in rows},
        "stage2_seconds": seconds,
        "stage1_seconds": stage1_seconds,
    }
    return BenchReport(tuple(lines), document)
