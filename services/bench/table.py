"""The paper's Table 1 and Figure 5 on a folder of sequences (``posetrellis bench table``).

Every configuration runs on every sequence as one batch benchmark submission
(:func:`services.jobs.submit.submit_batch`, the path of the API's ``POST /submissions``), its jobs in
parallel across the workers. The table is built from the jobs' result documents alone
(:func:`table_rows`, also what the API's benchmark route calls), so a table made from a submission
the API ran is the same as one made here. A configuration the job configuration refuses (its
stages do not exist yet) is a row saying so, never left out; so is a job that failed.

Figure 5 (:func:`figure5`): per sequence, each configuration's per-frame error over a 2-D
histogram of the errors of the frame's verified single-frame hypotheses (the detections the
temporal stage chooses from; lighter is denser), with the large torso turns of the ground truth
shaded.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.pipeline.evaluate import error_statistics

FloatArray = NDArray[np.float64]

TABLE_CONFIGS = ("single", "s-det", "s-det-pred", "st-det-pred", "papf")
"""The rows of the paper's Table 1, in its order."""

TURN_DEGREES = 45.0
TURN_SECONDS = 0.5
"""A large torso turn: the true torso turns by more than TURN_DEGREES within TURN_SECONDS."""


# -- rows from result documents (pure) ----------------------------------------------------------------
def person_frame_errors(result: Mapping[str, Any], smoothed: bool = False) -> list[float]:
    """The Eq. 8 errors (cm) of a result's answered person-frames, on-line or smoothed."""
    out = []
    for frame in result["frames"]:
        for p in frame.get("people") or ():
            src = p.get("smoothed") if smoothed else p
            err = None if src is None else src.get("error_cm")
            if err is not None:
                out.append(float(err))
    return out


def person_frame_errors_all(results: Sequence[Mapping[str, Any]], smoothed: bool = False) -> list[float]:
    """:func:`person_frame_errors` of several results, pooled."""
    return [e for r in results for e in person_frame_errors(r, smoothed)]


def _counts(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    keys = ("person_frames_truth", "answered", "missed", "false_answers")
    sums: dict[str, Any] = {}
    for k in keys:
        vals = [r["summary"].get(k) for r in results]
        sums[k] = None if any(v is None for v in vals) else int(sum(vals))
    truth = sums["person_frames_truth"]
    sums["miss_rate"] = None if not truth else sums["missed"] / truth
    return sums


def _stage_seconds(results: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    frames = sum(int(r["summary"]["frames"]) for r in results)
    out: dict[str, float | None] = {}
    for key, name in (("detect_task_seconds", "detect"), ("trajectory_seconds", "trajectory")):
        vals = [((r.get("job") or {}).get("timings") or {}).get(key) for r in results]
        known = [float(v) for v in vals if v is not None]
        out[name] = float(np.sum(known)) / frames if frames and len(known) == len(vals) else None
    return out


def row_of(config: str, sequence: str, results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One row of the table from the result documents it pools (one for a sequence, all for "all")."""
    online = error_statistics(person_frame_errors_all(results))
    smoothed = error_statistics(person_frame_errors_all(results, smoothed=True))
    frames = sum(int(r["summary"]["frames"]) for r in results)
    seconds = sum(float(r["summary"]["seconds_per_triplet"]) * int(r["summary"]["frames"]) for r in results)
    return {
        "config": config,
        "sequence": sequence,
        "available": True,
        "status": "done",
        "mean_cm": online["mean"],
        "std_cm": online["std"],
        "median_cm": online["median"],
        "p90_cm": online["p90"],
        "under_10cm": online["under_10"],
        "evaluated_person_frames": online["n"],
        "smoothed_mean_cm": smoothed["mean"],
        "smoothed_std_cm": smoothed["std"],
        "smoothed_median_cm": smoothed["median"],
        "smoothed_p90_cm": smoothed["p90"],
        **_counts(results),
        "frames": frames,
        "seconds_per_triplet": seconds / frames if frames else None,
        "stage_seconds_per_triplet": _stage_seconds(results),
        "jobs": [(r.get("job") or {}).get("id") for r in results],
    }


def missing_row(config: str, sequence: str, status: str, reason: str) -> dict[str, Any]:
    """A row without figures: the configuration is not available, or its job failed."""
    row: dict[str, Any] = {"config": config, "sequence": sequence, "available": False, "status": status}
    row["reason"] = f"{'not available' if status == 'not available' else status}: {reason}"
    for k in ("mean_cm", "std_cm", "median_cm", "p90_cm", "under_10cm", "seconds_per_triplet"):
        row[k] = None
    return row


def table_rows(
    results: Sequence[Mapping[str, Any]],
    configs: Sequence[str] = TABLE_CONFIGS,
    unavailable: Mapping[str, str] | None = None,
    failed: Sequence[Mapping[str, Any]] = (),
    sequences: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """The table's rows: per configuration, one per sequence and one pooled over them (``"all"``).

    Parameters
    ----------
    results : result documents of done jobs (``GET /jobs/{id}/result``), or their
        :func:`~services.pipeline.result.table_input`, any order
    configs : the rows' configurations, in order (default Table 1's)
    unavailable : configuration -> why it cannot run (the job configuration's refusal); its rows say
        ``"not available: <reason>"``
    failed : ``{"config", "sequence", "error"}`` of jobs that failed; their rows say so
    sequences : the sequences' names in order (default: as the results and failures name them)

    Returns
    -------
    list of dict
        Each with ``config``, ``sequence``, ``available``, ``status``, ``mean_cm``, ``std_cm``,
        ``median_cm``, ``p90_cm``, ``under_10cm``, ``seconds_per_triplet`` (null where not available,
        with a ``reason``), and for done rows the smoothed statistics, ``person_frames_truth``,
        ``answered``, ``missed``, ``false_answers``, ``miss_rate``, ``frames``,
        ``stage_seconds_per_triplet`` and the job ids. Errors pool the answered person-frames; the
        seconds are per frame of all pooled jobs.
    """
    unavailable = dict(unavailable or {})
    by: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    names: list[str] = list(sequences or [])
    for r in results:
        key = (str(r["config"]["name"]), str(r["sequence"]["name"]))
        by.setdefault(key, []).append(r)
        if key[1] not in names:
            names.append(key[1])
    fails = {(str(f["config"]), str(f["sequence"])): str(f["error"]) for f in failed}
    for _, s in fails:
        if s not in names:
            names.append(s)
    rows = []
    for c in configs:
        if c in unavailable:
            rows += [missing_row(c, s, "not available", unavailable[c]) for s in [*names, "all"]]
            continue
        done: list[Mapping[str, Any]] = []
        for s in names:
            if (c, s) in fails:
                rows.append(missing_row(c, s, "failed", fails[(c, s)]))
            elif (c, s) in by:
                rows.append(row_of(c, s, by[(c, s)]))
                done += by[(c, s)]
            else:
                rows.append(missing_row(c, s, "missing", "no result for this sequence"))
        missing = [s for s in names if (c, s) not in by]
        if done and not missing:
            rows.append(row_of(c, "all", done))
        else:
            rows.append(
                missing_row(c, "all", "incomplete", f"no result for {', '.join(missing)}")
                if done
                else missing_row(c, "all", "missing", "no result for any sequence")
            )
    return rows


def _fmt(v: Any, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def table_markdown(doc: Mapping[str, Any]) -> str:
    """``table.md``: the rows as a Markdown table, with the provenance above it."""
    lines = [f"# {doc.get('title', 'Table 1')}", ""]
    for key in ("command", "commit", "date", "machine", "data", "library"):
        if doc.get(key) is not None:
            val = doc[key]
            if isinstance(val, Mapping):
                val = ", ".join(f"{k} {v}" for k, v in val.items() if not isinstance(v, Mapping | list))
            lines.append(f"- {key}: {val}")
    lines += [
        "",
        "Errors: Eq. 8 (mean distance over the 8 joints, cm) of the on-line answers over the answered "
        "person-frames; smoothed: the temporal configurations' answers once the window has passed. "
        "Misses and false answers are counted (roots matched within 1 m). Seconds: compute per frame "
        "(all cameras), all stages; detect / trajectory: the stage's task time per frame.",
        "",
        "| config | sequence | mean | std | median | p90 | < 10 cm | smoothed mean | answered | missed "
        "| false | s/triplet | detect | trajectory |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["rows"]:
        if not r["available"] or r["status"] != "done":
            lines.append(f"| {r['config']} | {r['sequence']} | {r['reason']} |" + " |" * 11)
            continue
        st = r["stage_seconds_per_triplet"]
        lines.append(
            f"| {r['config']} | {r['sequence']} | {_fmt(r['mean_cm'])} | {_fmt(r['std_cm'])} | "
            f"{_fmt(r['median_cm'])} | {_fmt(r['p90_cm'])} | {_fmt(r['under_10cm'], '.0%')} | "
            f"{_fmt(r['smoothed_mean_cm'])} | {r['answered']} of {r['person_frames_truth']} | {r['missed']} | "
            f"{r['false_answers']} | {_fmt(r['seconds_per_triplet'], '.2f')} | {_fmt(st['detect'], '.2f')} | "
            f"{_fmt(st['trajectory'], '.2f')} |"
        )
    mem = doc.get("peak_memory")
    if mem:
        lines += [
            "",
            "Peak resident memory per process (MiB): " + ", ".join(f"{m['role']} {m['mib']:.0f}" for m in mem),
        ]
    if doc.get("figures"):
        lines += [
            "",
            "Figure 5 per sequence: " + ", ".join(f"[{Path(f).name}]({Path(f).name})" for f in doc["figures"]),
        ]
    return "\n".join(lines) + "\n"


# -- Figure 5 -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SequenceCurves:
    """What one sequence's Figure 5 shows.

    Attributes
    ----------
    name : str
    fps : float
    curves : config -> ((F,) frame indices, (F,) error cm, NaN where not answered)
    detections : ((D,) frame index per hypothesis, (D,) its error cm): every verified hypothesis
    turns : list of (first, last) frame spans of large true torso turns
    """

    name: str
    fps: float
    curves: dict[str, tuple[NDArray[np.int64], FloatArray]]
    detections: tuple[NDArray[np.int64], FloatArray]
    turns: list[tuple[int, int]] = field(default_factory=list)


def error_curve(result: Mapping[str, Any]) -> tuple[NDArray[np.int64], FloatArray]:
    """Per frame of a result, the mean error (cm) of its answered people; NaN where none is answered."""
    idx, err = [], []
    for frame in result["frames"]:
        e = [float(p["error_cm"]) for p in frame.get("people") or () if p.get("error_cm") is not None]
        idx.append(int(frame["index"]))
        err.append(float(np.mean(e)) if e else np.nan)
    return np.asarray(idx, dtype=np.int64), np.asarray(err, dtype=np.float64)


def torso_turns(
    frames: Sequence[int],
    phi: Sequence[float],
    fps: float,
    degrees: float = TURN_DEGREES,
    seconds: float = TURN_SECONDS,
) -> list[tuple[int, int]]:
    """Spans of frames where the torso turns (``torso_phi``, radians) by more than ``degrees`` within ``seconds``.

    Parameters
    ----------
    frames : (F,) consecutive frame indices
    phi : (F,) true torso turn, radians (wrapping)
    fps : float, Hz
    """
    f = np.asarray(frames, dtype=np.int64)
    a = np.unwrap(np.asarray(phi, dtype=np.float64))
    if f.size != a.size:
        raise ValueError(f"frames and phi must have the same length, got {f.size} and {a.size}")
    w = max(1, round(seconds * fps))
    if f.size <= w:
        return []
    turning = np.zeros(f.size, dtype=bool)
    big = np.abs(a[w:] - a[:-w]) > np.deg2rad(degrees)
    for start in np.flatnonzero(big):
        turning[start : start + w + 1] = True
    spans = []
    k: int = 0
    while k < f.size:
        if turning[k]:
            j: int = k
            while j + 1 < f.size and turning[j + 1]:
                j += 1
            spans.append((int(f[k]), int(f[j])))
            k = j + 1
        else:
            k += 1
    return spans


def figure5(curves: SequenceCurves, path: str | os.PathLike[str], max_error_cm: float = 60.0) -> None:
    """Write one sequence's Figure 5 as a PNG (matplotlib, Agg), through a temporary name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.io.files import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(10, 4), dpi=110)
    det_f, det_e = curves.detections
    frames = np.concatenate([c[0] for c in curves.curves.values()] + [det_f])
    lo, hi = (int(np.min(frames)), int(np.max(frames))) if len(frames) else (0, 1)
    if det_f.size:
        ax.hist2d(
            det_f,
            np.minimum(det_e, max_error_cm),
            bins=[np.arange(lo - 0.5, hi + 1.5), np.linspace(0, max_error_cm, 41)],
            cmap="gray",
            cmin=1,
            zorder=0,
        )
    ax.set_facecolor("0.1")  # empty bins dark, as in the paper: lighter is denser
    for a, b in curves.turns:
        ax.axvspan(a - 0.5, b + 0.5, color="tab:orange", alpha=0.25, lw=0, zorder=1)
    for name, (f, e) in curves.curves.items():
        ax.plot(f, np.minimum(e, max_error_cm), lw=1.3, label=name, zorder=2)
    ax.set_xlim(lo - 0.5, hi + 0.5)
    ax.set_ylim(0, max_error_cm)
    ax.set_xlabel(f"frame ({curves.fps:g} fps)")
    ax.set_ylabel("error (cm, Eq. 8)")
    turn = " ; shaded: torso turns > 45 deg in 0.5 s" if curves.turns else ""
    ax.set_title(f"{curves.name}: per-frame error; backdrop: single-frame detections (lighter = denser){turn}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


# -- running a submission ---------------------------------------------------------------------------------
def provenance(repo_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The commit (with ``-dirty`` when the tree has changes), the date and the machine."""
    root = Path(repo_dir) if repo_dir is not None else Path(__file__).resolve().parents[2]
    commit = None
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        if dirty:
            commit += "-dirty"
    except (OSError, subprocess.CalledProcessError):
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    return {
        "commit": commit,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": {
            "host": platform.node(),
            "cpus": os.cpu_count(),
            "memory_gib": mem,
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
    }


def _peak_rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def process_tree_peak_memory(pid: int) -> list[dict[str, Any]]:
    """Peak resident memory (``VmHWM``, MiB) of a process and its children (Linux ``/proc``; empty elsewhere)."""
    out = []
    todo = [(pid, "worker pool")]
    while todo:
        p, role = todo.pop()
        mib = _peak_rss_mib(p)
        if mib is not None:
            out.append({"pid": p, "role": role, "mib": mib})
        try:
            children = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            children = []
        todo += [(int(c), "worker process") for c in children]
    return out


@dataclass
class TableRun:
    """What :func:`run_table` produced: the table document and each sequence's Figure 5 data."""

    document: dict[str, Any]
    figures: list[SequenceCurves]


def resolve_configs(configs: Sequence[str], resolve: Callable[[str], Any]) -> tuple[list[Any], dict[str, str]]:
    """The configurations ``resolve`` accepts, and why it refuses the others (its ``ValueError``)."""
    ok, refused = [], {}
    for c in configs:
        try:
            ok.append(resolve(c))
        except ValueError as exc:
            refused[c] = str(exc).strip().splitlines()[0]
    return ok, refused


def _detections(session: Any, job_id: int, truth: Any) -> tuple[NDArray[np.int64], FloatArray]:
    """Every verified hypothesis's error (cm) per frame, against the true person nearest its detection."""
    from services.body.model import forward_kinematics, joint_distance
    from services.persistence import repositories as repo

    frames: list[int] = []
    errors: list[float] = []
    for obs in repo.observations(session, job_id):
        people = truth(obs.index) if truth is not None else {}
        if not people:
            continue
        true = list(people.values())
        for p in obs.people:
            h = p.hypotheses
            if len(h.poses) == 0:
                continue
            d = [float(np.linalg.norm(t[0] - p.position)) for t in true]
            k = int(np.argmin(d))
            if d[k] > 1.0:
                continue
            e = joint_distance(forward_kinematics(h.poses, h.roots), true[k]) * 100.0
            frames += [obs.index] * len(e)
            errors += [float(x) for x in e]
    return np.asarray(frames, dtype=np.int64), np.asarray(errors, dtype=np.float64)


def _turns(folder: str, fps: float) -> list[tuple[int, int]]:
    from services.io.sequence import read_true_poses

    truth = read_true_poses(folder)
    if truth is None:
        return []
    frames = sorted(truth.poses)
    pid = min({p for f in frames for p in truth.poses[f]}, default=None)
    if pid is None:
        return []
    own = [f for f in frames if pid in truth.poses[f]]
    return torso_turns(own, [truth.poses[f][pid][0][0] for f in own], fps)


def run_table(
    settings: Any,
    app: Any,
    sequences: Sequence[str | os.PathLike[str]],
    configs: Sequence[str],
    resolve: Callable[[str], Any],
    *,
    name: str = "bench table",
    timeout: float | None = None,
    pool_pid: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> TableRun:
    """Run ``configs`` on ``sequences`` as one submission and build the table and Figure 5's data.

    Parameters
    ----------
    settings, app : the job pipeline's settings and Celery client (workers must be running)
    sequences : sequence folders or archives
    configs : configuration names, in the table's order
    resolve : name -> PipelineConfig (``services.jobs.configure.resolve_config`` with the options);
        a ``ValueError`` makes the configuration's rows "not available"
    pool_pid : the local worker pool's process id, to record its processes' peak memory
    """
    from tqdm import tqdm

    from services.io.sequence import load_sequence
    from services.jobs import status as job_status
    from services.jobs import submit
    from services.persistence.db import transaction
    from services.persistence.storage import store_sequence

    started = time.perf_counter()
    ok, unavailable = resolve_configs(configs, resolve)
    stored = [store_sequence(p, settings.sequences_dir) for p in sequences]
    with transaction(settings.database_url) as s:
        recs = [submit.record_sequence(s, st) for st in stored]
        seq_ids = [int(r.id) for r in recs]
        seq_names = [str(r.name) for r in recs]
        paths = [str(r.storage_path) for r in recs]
        fps = [float(r.fps) for r in recs]
        sub_id: int | None = None
        job_ids: list[int] = []
        if ok:
            sub, job_ids = submit.submit_batch(s, app, name, seq_ids, ok)
            sub_id = int(sub.id)
    job_config = [c.name for _ in seq_ids for c in ok]
    bars = {
        c.name: tqdm(total=1, desc=f"{c.name:<12}", unit="frame", file=sys.stderr, disable=None if progress else True)
        for c in ok
    }

    def show(statuses: list[dict[str, Any]]) -> None:
        for c, bar in bars.items():
            mine = [st for st, jc in zip(statuses, job_config, strict=True) if jc == c]
            bar.total = sum(2 * max(st["frames_total"], 1) for st in mine)
            bar.n = sum(st["frames_detected"] + st["frames_tracked"] for st in mine)
            bar.set_postfix_str(f"{sum(st['status'] in ('done', 'failed') for st in mine)} of {len(mine)} jobs")
            bar.refresh()

    statuses = job_status.wait_all(settings, app, job_ids, show, timeout=timeout) if job_ids else []
    for bar in bars.values():
        bar.close()
    memory = process_tree_peak_memory(pool_pid) if pool_pid is not None else []
    results, failed = [], []
    figures: list[SequenceCurves] = []
    seq_of_job = {j: k for k, j in zip([k for k in range(len(seq_ids)) for _ in ok], job_ids, strict=True)}
    with transaction(settings.database_url) as s:
        for st, jc in zip(statuses, job_config, strict=True):
            if st["status"] == "done":
                results.append(job_status.job_result(s, st["id"]))
            else:
                failed.append({"config": jc, "sequence": seq_names[seq_of_job[st["id"]]], "error": st["error"]})
        for k, sname in enumerate(seq_names):
            mine = [r for r in results if r["sequence"]["id"] == seq_ids[k]]
            if not mine:
                continue
            seq = load_sequence(paths[k])
            try:
                truth = seq.groundtruth.people if seq.groundtruth is not None else None
            finally:
                seq.close()
            with_poses = [r for r in mine if r["config"].get("library") is not None]
            det = _detections(s, int(with_poses[0]["job"]["id"]), truth) if with_poses and truth else None
            figures.append(
                SequenceCurves(
                    name=sname,
                    fps=fps[k],
                    curves={str(r["config"]["name"]): error_curve(r) for r in mine},
                    detections=det if det is not None else (np.zeros(0, np.int64), np.zeros(0)),
                    turns=_turns(paths[k], fps[k]),
                )
            )
    rows = table_rows(results, configs, unavailable, failed, seq_names)
    first: dict[str, Any] = {}
    for r in results:
        first.setdefault(str(r["config"]["name"]), r["config"])
    library = next((c.get("library") for c in first.values() if c.get("library")), None)
    library_hash = next((c.get("library_hash") for c in first.values() if c.get("library_hash")), None)
    document = {
        "title": f"Table 1 on {', '.join(seq_names)}",
        "command": command,
        **provenance(),
        "data": [os.fspath(p) for p in sequences],
        "sequences": [{"id": i, "name": n, "path": p} for i, n, p in zip(seq_ids, seq_names, paths, strict=True)],
        "library": {"path": library, "content_hash": library_hash},
        "submission_id": sub_id,
        "configs": {c: first.get(c) for c in configs if c not in unavailable},
        "unavailable": unavailable,
        "rows": rows,
        "peak_memory": memory,
        "wall_seconds": time.perf_counter() - started,
    }
    return TableRun(document, figures)


def write_table(run: TableRun, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``table.json``, ``table.md`` and ``figure5-<sequence>.png`` into ``out``; returns the files."""
    from services.io.files import atomic_write_bytes, write_json

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for f in run.figures:
        path = folder / f"figure5-{f.name}.png"
        figure5(f, path)
        written.append(path)
    doc = dict(run.document)
    doc["figures"] = [p.name for p in written]
    write_json(folder / "table.json", doc)
    atomic_write_bytes(folder / "table.md", table_markdown(doc).encode("utf-8"))
    return [folder / "table.json", folder / "table.md", *written]
