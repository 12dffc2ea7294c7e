"""``posetrellis bench pruning`` and ``fit occupancy``: what each pruning step of a library removes, and
whether real poses stay representable (issue 17).

The learned plausibility model is fitted on the *training* clips of the split file
(:func:`services.scene.synth.read_split`, the clips ``synth --preset train`` uses) and nothing else;
coverage is measured on the training and on the benchmark clips (``station12``'s), every frame of each
clip retargeted at 20 fps (:func:`services.motion.retarget.retarget`), the truth being the clip's
13-DOF angles through the default body (so the figure is the library's discretisation and pruning, not
the model's fit to the capture).
"""

from __future__ import annotations

import datetime
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.bench.report import BenchReport
from services.body.model import DEFAULT_BODY, anatomically_plausible
from services.hypotheses.grid import (
    ARM_LEFT,
    HEAD,
    TORSO_TILT,
    body_configurations,
    configuration_factors,
    factor_states,
    rest_pose,
)
from services.hypotheses.library import LibraryParams
from services.hypotheses.pruning import (
    ARM_RULES,
    coverage,
    fit_occupancy,
    nearest_states,
    occupancy_from_dict,
    pruning_masks,
    summarise,
)

FloatArray = NDArray[np.float64]
FPS = 20.0


def clip_angles(data_dir: str | Path, part: str) -> list[tuple[str, FloatArray]]:
    """The 13-DOF angles ``(F, 13)`` of every clip of the split's ``part`` (``train`` or ``benchmark``), at 20 fps."""
    from services.motion.clips import load_clip
    from services.motion.retarget import retarget
    from services.scene.synth import read_split

    if part not in ("train", "benchmark"):
        raise ValueError(f"part must be 'train' or 'benchmark', got {part!r}")
    root = Path(data_dir) / "mocap"
    if not root.is_dir():
        raise ValueError(f"{root}: no such folder (the motion-capture clips)")
    out = []
    for rel in read_split()[part]:
        path = root / rel
        if not path.is_file():
            raise ValueError(f"{path}: clip named in the split file is missing")
        out.append((Path(rel).name, retarget(load_clip(path), FPS).angles))
    return out


def fit_document(
    data_dir: str | Path, params: LibraryParams, rules: Sequence[str], margin: int, min_frames: int
) -> dict[str, Any]:
    """The learned model of the training clips for ``params``' states, with where it came from."""
    clips = clip_angles(data_dir, "train")
    occ = fit_occupancy([a for _, a in clips], params.angle_states(), rules, margin=margin, min_frames=min_frames)
    return {
        "about": (
            "Plausibility model of the exemplar library (services.hypotheses.pruning.fit_occupancy): the "
            "states real people take, per arm (both arms pooled), torso tilt and head, fitted on the training "
            "clips of services/motion/split.json only. 'occupancy' is what LibraryParams.occupancy holds."
        ),
        "states": [list(np.round(np.rad2deg(s), 6)) for s in params.angle_states()],
        "rules": list(rules),
        "clips": [name for name, _ in clips],
        "frames": int(sum(len(a) for _, a in clips)),
        "fps": FPS,
        "date": datetime.date.today().isoformat(),
        "occupancy": occ.to_dict(),
        "frame_counts": {
            "arm": occ.arm_frames.tolist(),
            "tilt": occ.tilt_frames.tolist(),
            "head": occ.head_frames.tolist(),
        },
    }


def _count(params: LibraryParams, steps: Sequence[str], collide: bool) -> int:
    """Poses per elevation set after ``steps`` (with the collision test when ``collide``, else the product)."""
    states = params.angle_states()
    occ = occupancy_from_dict(params.occupancy, states) if params.occupancy is not None else None
    keep = pruning_masks(states, steps, occ) if steps else None
    n_phi = len(states[0])
    if not collide:
        sizes = []
        rest = rest_pose()
        for cols, mask in (
            (TORSO_TILT, None if keep is None else keep.tilt),
            (HEAD, None if keep is None else keep.head),
            (ARM_LEFT, None if keep is None else keep.left),
            (ARM_LEFT, None if keep is None else keep.right),
        ):
            _, vals = factor_states(states, cols)
            P = np.repeat(rest[None], len(vals), axis=0)
            P[:, list(cols)] = vals
            ok = anatomically_plausible(P)
            if mask is not None:
                ok &= mask
            sizes.append(int(ok.sum()))
        return int(np.prod(sizes, dtype=np.int64)) * n_phi
    cfg = body_configurations(states, tolerance=params.collision_tolerance, materialise=False, keep=keep)
    return cfg.n_configs * n_phi


def bench_pruning(data_dir: str | Path, params: LibraryParams, baseline_stride: int = 4) -> BenchReport:
    """Per pruning step of ``params`` the poses it removes; the coverage of training and benchmark frames.

    Parameters
    ----------
    data_dir : the data folder (``<data>/mocap``)
    params : LibraryParams
        Its ``pruning`` steps are counted in order, then the collision test.
    baseline_stride : int
        The coverage without the extra pruning (the grid as before) is measured on every this-many-th
        frame (it searches all arm states); 0 skips it.
    """
    if baseline_stride < 0:
        raise ValueError(f"baseline_stride must be >= 0, got {baseline_stride}")
    states = params.angle_states()
    t0 = time.perf_counter()
    lines = [
        f"pruning of preset {params.preset!r}: steps {list(params.pruning) or 'none'}, then self-collision; "
        "poses per elevation set"
    ]
    rows: list[dict[str, Any]] = []
    grid = _count(params, (), False)
    full = int(np.prod([len(s) for s in states[1:]], dtype=np.int64)) * len(states[0])
    rows.append({"step": "grid", "poses": full, "removed": 0, "alone": 0, "reason": "every combination"})
    rows.append(
        {
            "step": "body model rules",
            "poses": grid,
            "removed": full - grid,
            "alone": full - grid,
            "reason": "joint limits, arm across the midline only in front, raised arm not backwards",
        }
    )
    prev = grid
    for k, step in enumerate(params.pruning):
        n = _count(params, params.pruning[: k + 1], False)
        alone = grid - _count(params, (step,), False)
        reason = ARM_RULES[step].reason if step in ARM_RULES else "learned from the training clips"
        rows.append({"step": step, "poses": n, "removed": prev - n, "alone": alone, "reason": reason})
        prev = n
    valid = _count(params, params.pruning, True)
    rows.append(
        {"step": "self-collision", "poses": valid, "removed": prev - valid, "alone": None, "reason": "shape model"}
    )
    lines.append(f"{'step':<22} {'poses kept':>15} {'removed':>15} {'alone':>15}  reason")
    for r in rows:
        shown = "" if r["alone"] is None else f"{r['alone']:,}"
        lines.append(f"{r['step']:<22} {r['poses']:>15,} {r['removed']:>15,} {shown:>15}  {r['reason']}")
    lines.append(
        "(removed: by the step after the ones above it, without the collision test until its row; alone: by the "
        "step on its own from the body model's rules)"
    )

    clips = {part: clip_angles(data_dir, part) for part in ("train", "benchmark")}
    frames = {part: np.concatenate([a for _, a in c]) for part, c in clips.items()}

    # frames whose own nearest arm state a rule removes (for the redundancy rules they are represented by the kept
    # state with the same joints)
    arm_states = [states[c] for c in ARM_LEFT]
    _, arm_vals = factor_states(states, ARM_LEFT)
    rule_hits: dict[str, dict[str, int]] = {}
    for step in params.pruning:
        if step not in ARM_RULES:
            continue
        removes = ARM_RULES[step].removes(arm_vals, arm_states, DEFAULT_BODY)
        rule_hits[step] = {}
        for part, A in frames.items():
            X = np.concatenate([A[:, 3:7], A[:, 7:11]])
            idx = np.stack([nearest_states(X[:, j], arm_states[j]) for j in range(4)], axis=1)
            flat = np.ravel_multi_index(tuple(idx.T), tuple(len(s) for s in arm_states))
            rule_hits[step][part] = int(removes[flat].sum())
    if rule_hits:
        lines.append(
            "arm-frames (two per frame) whose nearest arm state a rule removes: "
            + "; ".join(f"{s}: train {h['train']}, benchmark {h['benchmark']}" for s, h in rule_hits.items())
        )
    occ = occupancy_from_dict(params.occupancy, states) if params.occupancy is not None else None
    keep = pruning_masks(states, params.pruning, occ) if params.pruning else None
    factors = configuration_factors(states, tolerance=params.collision_tolerance, keep=keep)
    cov: dict[str, Any] = {}
    for part, A in frames.items():
        cov[part] = {"pruned_all_frames": dict(summarise(coverage(A, states, factors)))}
    if baseline_stride and params.pruning:
        before = configuration_factors(states, tolerance=params.collision_tolerance)
        rules = tuple(s for s in params.pruning if s in ARM_RULES)
        rules_only = (
            configuration_factors(states, tolerance=params.collision_tolerance, keep=pruning_masks(states, rules))
            if rules and len(rules) < len(params.pruning)
            else None
        )
        for part, A in frames.items():
            sub = A[::baseline_stride]
            cov[part]["before_strided"] = dict(summarise(coverage(sub, states, before)))
            if rules_only is not None:
                cov[part]["rules_strided"] = dict(summarise(coverage(sub, states, rules_only)))
            cov[part]["pruned_strided"] = dict(summarise(coverage(sub, states, factors)))
    lines.append(
        "coverage: Eq. 8 distance from each clip frame (13-DOF angles, default body, torso centres aligned) to the "
        "nearest library pose (exact, factorised)"
    )
    lines.append(
        f"{'clips':<10} {'library':<36} {'frames':>7} {'<=5 cm':>7} {'<=10 cm':>8} {'mean cm':>8} {'p95 cm':>7}"
    )
    names = {
        "pruned_all_frames": "pruned, all frames",
        "before_strided": f"before pruning, every {baseline_stride}th frame",
        "rules_strided": f"rules only, every {baseline_stride}th frame",
        "pruned_strided": f"pruned, every {baseline_stride}th frame",
    }
    for part, c in cov.items():
        for key, s in c.items():
            lines.append(
                f"{part:<10} {names[key]:<36} {int(s['frames']):>7} {s['within_5cm']:>7.4f} {s['within_10cm']:>8.4f} "
                f"{s['mean_cm']:>8.2f} {s['p95_cm']:>7.2f}"
            )
    lines.append(
        f"{len(clips['train'])} training clips ({len(frames['train'])} frames), {len(clips['benchmark'])} benchmark "
        f"clips ({len(frames['benchmark'])} frames) at {FPS:g} fps; {time.perf_counter() - t0:.0f} s"
    )
    doc = {
        "preset": params.preset,
        "pruning": list(params.pruning),
        "steps": rows,
        "rule_frames": rule_hits,
        "coverage": cov,
        "baseline_stride": baseline_stride,
        "clips": {part: [n for n, _ in c] for part, c in clips.items()},
    }
    return BenchReport(lines=tuple(lines), document=doc)
