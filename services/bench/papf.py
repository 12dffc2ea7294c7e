"""``posetrellis bench papf``: the particle filter baseline on whole sequences, and what it does on fast torso turns.

Each sequence goes through ``papf``'s stage 1 (pre-processing and the evidence, no library) and its
stage 2 (:class:`services.pipeline.papf.PapfStage`, initialised from ``groundtruth_angles.json``), the
same functions the job pipeline runs. Reported: the on-line errors (Eq. 8) over the answered
person-frames (mean, std, median, 90th percentile), answered, missed and false answers, seconds per
triplet (CPU time of this process, both stages), and per sequence the same.

**Large torso turns** are found in the ground truth (:func:`torso_turns`): a turn is a maximal run of
frames in which the true torso heading turns faster than ``min_speed_deg_s`` (its frame-to-frame change,
wrapped, times the frame rate, smoothed over 5 frames), kept when the heading changes by at least
``min_turn_deg`` over the run. For each, :func:`turn_report` gives the filter's Eq. 8 error and its torso
heading error (the wrapped difference between the answer's and the true ``torso_phi``, degrees) in the
``before`` frames before the turn, during it, and in the ``after`` frames after it; a turn counts as
**lost** when the heading error stays above 90 degrees over the frames after it (the filter kept a
heading the torso had left, or turned the wrong way).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.bench.report import BenchReport
from services.bench.temporal import data_kind

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Turn:
    """A large turn of one true person's torso: frames ``start`` to ``end`` (inclusive)."""

    person: int
    start: int
    end: int
    turn_deg: float
    peak_deg_s: float


def heading_speed(phi: Sequence[float] | FloatArray, fps: float, smooth: int = 5) -> FloatArray:
    """Torso heading speed (degrees per second, signed) of a heading series ``(T,)`` radians, one value per frame.

    Frame-to-frame changes are wrapped to ``(-pi, pi]``, scaled by ``fps`` and averaged over ``smooth`` frames."""
    from services.temporal.motion import wrap_delta

    a = np.asarray(phi, dtype=np.float64).reshape(-1)
    if a.size < 2:
        return np.zeros(a.size)
    d = np.degrees(wrap_delta(np.diff(a))) * fps
    d = np.concatenate([d[:1], d])
    k = max(1, int(smooth))
    out: FloatArray = np.convolve(d, np.ones(k) / k, mode="same")
    return out


def torso_turns(
    frames: Sequence[int],
    phi: Sequence[float] | FloatArray,
    fps: float,
    person: int = 0,
    min_speed_deg_s: float = 60.0,
    min_turn_deg: float = 90.0,
) -> list[Turn]:
    """The large turns in one person's true torso heading ``phi (T,)`` radians at consecutive ``frames``."""
    from services.temporal.motion import wrap_delta

    f = np.asarray(frames, dtype=np.int64).reshape(-1)
    a = np.asarray(phi, dtype=np.float64).reshape(-1)
    if f.shape != a.shape:
        raise ValueError(f"one heading per frame: {f.shape[0]} frames, {a.shape[0]} headings")
    v = heading_speed(a, fps)
    fast = np.abs(v) > min_speed_deg_s
    out = []
    k = 0
    while k < len(f):
        if not fast[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(f) and fast[j + 1] and np.sign(v[j + 1]) == np.sign(v[k]):
            j += 1
        turn = float(np.degrees(np.sum(wrap_delta(np.diff(a[k : j + 1]))))) if j > k else 0.0
        if abs(turn) >= min_turn_deg:
            out.append(Turn(int(person), int(f[k]), int(f[j]), turn, float(np.max(np.abs(v[k : j + 1])))))
        k = j + 1
    return out


def turn_report(
    turn: Turn,
    errors: Mapping[int, float],
    heading_errors: Mapping[int, float],
    before: int = 10,
    after: int = 10,
) -> dict[str, Any]:
    """The filter's errors around one turn: mean Eq. 8 error (cm) and mean torso heading error (degrees)
    before, during and after it, and whether the heading was lost (above 90 degrees throughout after it).

    ``errors`` and ``heading_errors`` map frame indices to the answer's errors for the turn's person
    (frames without an answer left out)."""

    def mean(m: Mapping[int, float], a: int, b: int) -> float | None:
        v = [m[i] for i in range(a, b + 1) if i in m]
        return float(np.mean(v)) if v else None

    windows = {
        "before": (turn.start - before, turn.start - 1),
        "during": (turn.start, turn.end),
        "after": (turn.end + 1, turn.end + after),
    }
    after_h = [heading_errors[i] for i in range(turn.end + 1, turn.end + after + 1) if i in heading_errors]
    return {
        "person": turn.person,
        "frames": [turn.start, turn.end],
        "turn_deg": turn.turn_deg,
        "peak_deg_s": turn.peak_deg_s,
        **{f"error_cm_{k}": mean(errors, a, b) for k, (a, b) in windows.items()},
        **{f"heading_error_deg_{k}": mean(heading_errors, a, b) for k, (a, b) in windows.items()},
        "lost": bool(after_h) and min(after_h) > 90.0,
    }


def bench_papf(
    paths: Sequence[Path],
    *,
    papf: Mapping[str, Any] | None = None,
    frames: int | None = None,
    seed: int = 0,
    progress: bool = True,
    data: str | os.PathLike[str] | None = None,
) -> BenchReport:
    """Run ``papf`` on each sequence and report its errors, misses, speed and its errors around large torso turns.

    Parameters
    ----------
    paths : sequence of Path
        Sequences with ``groundtruth.json`` and ``groundtruth_angles.json``.
    papf : mapping, optional
        :class:`~services.baselines.papf.PapfConfig` overrides.
    frames : int, optional
        Only the first ``frames`` frames of each sequence (default: all of them).
    seed : int
        The job seed.
    """
    from tqdm import tqdm

    from services.body.model import POSE_INDEX
    from services.io.sequence import open_sequence, read_true_poses
    from services.pipeline.config import job_chunks, job_config
    from services.pipeline.evaluate import error_statistics, match_people, miss_counts
    from services.pipeline.frames import sequence_backgrounds
    from services.pipeline.papf import NO_TRUE_POSES, PapfStage
    from services.pipeline.stages import detect_chunk
    from services.temporal.motion import wrap_delta

    if not paths:
        raise ValueError("no sequences to run")
    config = job_config("papf", {"papf": dict(papf)} if papf else None, seed=seed)
    phi = POSE_INDEX["torso_phi"]
    answers_all, evals_all = [], []
    per_sequence: list[dict[str, Any]] = []
    turns_all: list[dict[str, Any]] = []
    seconds = 0.0
    n_frames = 0
    kinds = set()
    for path in paths:
        kinds.add(data_kind(path))
        with open_sequence(path) as seq:
            gt = seq.groundtruth
            true = read_true_poses(seq.root)
            if gt is None or true is None:
                raise ValueError(f"{path}: {NO_TRUE_POSES if true is None else 'no groundtruth.json'}")
            indices = list(seq.indices)[: frames or None]
            wanted = set(indices)
            backgrounds = sequence_backgrounds(seq)
            t0 = time.process_time()
            stage = PapfStage(config, seq.rig, true.people, gt.people)
            bar = tqdm(total=len(indices), desc=path.name, disable=not progress, leave=False)
            steps = []
            for chunk in job_chunks(seq.indices, config):
                chunk = [i for i in chunk if i in wanted]
                if not chunk:
                    continue
                for obs in detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, backgrounds):
                    steps.append(stage.step(obs))
                bar.update(len(chunk))
            bar.close()
            s = time.process_time() - t0
            seconds += s
            n_frames += len(indices)
            fps = float(seq.rig.fps or config.motion.fps)
        answers = [a for st in steps for a in st.frame.answers]
        ev = [st.frame.evaluation for st in steps if st.frame.evaluation is not None]
        answers_all.extend(answers)
        evals_all.extend(ev)
        # each answer's true person (the evaluation's matching) for its heading error
        errors: dict[int, dict[int, float]] = {}
        heading: dict[int, dict[int, float]] = {}
        for st in steps:
            i = st.frame.frame_index
            people = true.people(i)
            ids = sorted(people)
            posed = [a for a in st.frame.answers if a.online.angles is not None]
            if not ids or not posed:
                continue
            pairs = match_people(
                np.array([a.online.root for a in posed]), np.array([people[t][1] for t in ids], dtype=np.float64)
            )
            for k, t in pairs:
                a = posed[k]
                assert a.online.angles is not None
                if a.online.error_cm is not None:
                    errors.setdefault(ids[t], {})[i] = a.online.error_cm
                d = wrap_delta(a.online.angles[phi] - people[ids[t]][0][phi])
                heading.setdefault(ids[t], {})[i] = abs(float(np.degrees(d)))
        turns = []
        for pid in sorted({p for i in indices for p in true.people(i)}):
            fr = [i for i in indices if pid in true.people(i)]
            series = [true.people(i)[pid][0][phi] for i in fr]
            for turn in torso_turns(fr, series, fps, pid):
                turns.append({"sequence": path.name, **turn_report(turn, errors.get(pid, {}), heading.get(pid, {}))})
        turns_all.extend(turns)
        on = error_statistics([a.online.error_cm for a in answers])
        per_sequence.append(
            {
                "sequence": path.name,
                "frames": len(indices),
                "kind": data_kind(path),
                "mean_error_cm": on["mean"],
                "median_error_cm": on["median"],
                **miss_counts(ev),
                "seconds_per_triplet": s / max(len(indices), 1),
                "late_inits": stage.state.late_inits,
                "handovers": stage.state.handovers,
                "uninitialised": stage.state.uninitialised,
                "turns": len(turns),
                "heading_error_deg_mean": float(np.mean([v for h in heading.values() for v in h.values()]))
                if heading
                else None,
            }
        )
    on = error_statistics([a.online.error_cm for a in answers_all])
    summary = {"online": on, **miss_counts(evals_all), "seconds_per_triplet": seconds / max(n_frames, 1)}
    pc = config.papf

    def f(x: Any, w: int = 5) -> str:
        return "-".rjust(w) if x is None else f"{x:{w}.1f}"

    lines = [
        f"bench papf: {len(paths)} sequence(s) ({', '.join(sorted(kinds))}) from {data or paths[0]}, "
        f"{n_frames} frames; "
        f"{pc.particles} particles, {pc.layers} layers, survival rate {pc.survival_rate:g}, seed {seed}",
        "",
        f"{'sequence':18s} {'frames':>6s} {'mean/median cm':>15s} {'answered/truth':>15s} {'missed':>7s} "
        f"{'false':>6s} {'s/triplet':>9s} {'heading err deg':>15s} {'turns':>5s}",
    ]
    for r in per_sequence:
        lines.append(
            f"{r['sequence']:18s} {r['frames']:6d} {f(r['mean_error_cm'])} / {f(r['median_error_cm'])}  "
            f"{str(r['answered']) + '/' + str(r['person_frames_truth']):>15s} {r['missed']:7d} {r['false_answers']:6d} "
            f"{r['seconds_per_triplet']:9.2f} {f(r['heading_error_deg_mean'], 15)} {r['turns']:5d}"
        )
    lines += [
        "",
        f"all: {f(on['mean'])} cm mean, {f(on['std'])} std, {f(on['median'])} median, {f(on['p90'])} p90 over "
        f"{on['n']} answered person-frames; answered {summary['answered']} of {summary['person_frames_truth']}, "
        f"{summary['missed']} missed, {summary['false_answers']} false answers; "
        f"{summary['seconds_per_triplet']:.2f} s CPU per triplet",
        "",
        f"large torso turns (>= 90 deg at > 60 deg/s): {len(turns_all)}, lost {sum(t['lost'] for t in turns_all)}",
        f"{'sequence':18s} {'person':>6s} {'frames':>11s} {'turn deg':>8s} {'peak deg/s':>10s} "
        f"{'error cm before/during/after':>29s} {'heading err deg before/during/after':>36s} lost",
    ]
    for tr in turns_all:
        lines.append(
            f"{tr['sequence']:18s} {tr['person']:6d} {tr['frames'][0]:5d}-{tr['frames'][1]:<5d} {tr['turn_deg']:8.0f} "
            f"{tr['peak_deg_s']:10.0f} {f(tr['error_cm_before'], 9)}/{f(tr['error_cm_during'], 9)}/"
            f"{f(tr['error_cm_after'], 9)} {f(tr['heading_error_deg_before'], 11)}/"
            f"{f(tr['heading_error_deg_during'], 11)}/{f(tr['heading_error_deg_after'], 12)} "
            f"{'yes' if tr['lost'] else 'no'}"
        )
    document = {
        "summary": summary,
        "sequences": per_sequence,
        "turns": turns_all,
        "frames": n_frames,
        "papf": pc.to_dict(),
        "seed": seed,
        "data_kinds": sorted(kinds),
        "errors": [a.online.error_cm for a in answers_all],
    }
    return BenchReport(tuple(lines), document)
