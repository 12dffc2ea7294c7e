"""Fitting the motion model on the training clips (``posetrellis fit motion``).

The clips are the ``train`` list of the split file (:data:`services.scene.synth.SPLIT_FILE`),
read from ``<data>/mocap`` and retargeted (:func:`services.motion.retarget.retarget`) at each frame
rate; a benchmark clip is refused. The model is fitted at the sequence frame rate; the same clips
at several other rates give the frame-rate law (:func:`services.temporal.motion.fit_fps_exponents`).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.motion.clips import load_clip
from services.motion.retarget import retarget
from services.scene.synth import read_split
from services.temporal.kalman import DEFAULT_MEASUREMENT_STD, fit_process_std, prediction_check
from services.temporal.motion import MotionModel, fit_fps_exponents, fit_motion_model, motion_roots

DEFAULT_RATES: tuple[float, ...] = (5.0, 7.5, 10.0, 15.0, 20.0, 30.0)
"""Frame rates of the frame-rate study: at most the clips' own 30 fps (above it retargeting only
interpolates, which would make any law look like constant velocity)."""


KALMAN_CHECK = (
    "one-frame-ahead predictions of the root's Kalman filter on the training clips' torso-centre trajectories "
    "measured with simulated Gaussian noise (seed 0), from frame 10 on: rms error and predicted std per axis, "
    "mean squared Mahalanobis distance (3 when calibrated) and the fraction within the 95 % ellipsoid"
)


def training_clip_paths(data: str | Path, clips: Sequence[str] | None = None) -> list[Path]:
    """The training clips' files under ``<data>/mocap`` (all of the split's ``train`` list, or ``clips``).

    Raises
    ------
    ValueError
        If a clip is a benchmark clip, is in neither list, or is missing.
    """
    root = Path(data) / "mocap"
    if not root.is_dir():
        raise ValueError(f"{root}: no such folder (--data is the folder holding mocap/)")
    split = read_split()
    benchmark = {Path(p).name for p in split["benchmark"]}
    train = {Path(p).name: p for p in split["train"]}
    wanted = list(split["train"]) if clips is None else list(clips)
    out = []
    for c in wanted:
        name = Path(c).name
        if name in benchmark:
            raise ValueError(f"{name} is a benchmark clip; the motion model is fitted on training clips only")
        if name not in train:
            raise ValueError(f"{name} is not a training clip of the split file")
        path = root / train[name]
        if not path.is_file():
            raise ValueError(f"{path}: training clip named in the split file is missing")
        out.append(path)
    return out


def fit_training_motion_model(
    data: str | Path,
    fps: float,
    rates: Sequence[float] = DEFAULT_RATES,
    clips: Sequence[str] | None = None,
    provenance: dict[str, Any] | None = None,
) -> MotionModel:
    """The motion model at ``fps`` from the training clips, with the frame-rate law fitted over ``rates``.

    Parameters
    ----------
    data : path
        The data folder holding ``mocap/``.
    fps : float, Hz
        The sequences' frame rate.
    rates : sequence of float, Hz
        The frame rates of the study; ``fps`` is added if absent. Empty: no study, every
        exponent 2.
    clips : sequence of str, optional
        A subset of the training clips (file names); default all of them.
    provenance : dict, optional
        Stored with the model (``command``); ``clips`` (paths under ``mocap/``), ``frames``,
        ``changes``, ``fps``, ``date`` and the study (``fps_study``) are added.
    """
    if not (np.isfinite(fps) and fps > 0) or any(not (np.isfinite(r) and r > 0) for r in rates):
        raise ValueError(f"frame rates must be positive, got fps={fps!r}, rates={list(rates)!r}")
    paths = training_clip_paths(data, clips)
    loaded = [load_clip(p) for p in paths]
    all_rates = sorted({float(r) for r in rates} | {float(fps)})
    models: dict[float, MotionModel] = {}
    process: dict[str, list[float]] = {}
    frames = 0
    check: dict[str, dict[str, float]] = {}
    for r in all_rates:
        motions = [retarget(c, r) for c in loaded]
        roots = [motion_roots(m) for m in motions]
        models[r] = fit_motion_model(motions, r, {"clips": [], "frames": 0}, roots=roots)
        process[f"{r:g}"] = fit_process_std(roots, 1.0 / r).tolist()
        if r == float(fps):
            frames = int(sum(m.n_frames for m in motions))
            q = models[r].root_process_std
            for noise in (0.001, DEFAULT_MEASUREMENT_STD):
                rng = np.random.default_rng(0)
                check[f"{noise:g}"] = prediction_check(roots, 1.0 / r, q, noise, rng)
    main = models[float(fps)]
    if len(models) > 1:
        exponents, evidence = fit_fps_exponents(list(models.values()), reference_fps=fps)
        evidence["root_process_std"] = process
    else:
        exponents, evidence = dict(main.exponents), {}
    mocap = Path(data) / "mocap"
    prov: dict[str, Any] = dict(provenance or {})
    prov.update(
        {
            "clips": [p.relative_to(mocap).as_posix() for p in paths],
            "frames": frames,
            "changes": int(main.groups["torso"].n),
            "fps": float(fps),
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "fps_study": evidence,
            "kalman_check": {"about": KALMAN_CHECK, "by_measurement_std_m": check},
        }
    )
    return MotionModel(
        fps=float(fps),
        groups=main.groups,
        exponents=exponents,
        root_process_std=main.root_process_std,
        provenance=prov,
        root_body=main.root_body,
    )
