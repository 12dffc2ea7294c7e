"""A job's answers against another system's 3D markers (Pose2Sim's TRC): per-joint distances.

Pose2Sim's markerless output is an estimate, not ground truth: these distances say how far two
systems are apart, and both err. Its markers (HALPE_26 / BODY_25-style, 21 in the demo's TRC) are
mapped to our joints as follows; everything is in the calibration's z-up world frame (the TRC read
with ``z_up=True``, :func:`services.io.trc.pose2sim_yup_to_zup`):

==============  =================================================================
our joint       Pose2Sim markers
==============  =================================================================
``head``        midpoint of ``Head`` (top of the head) and ``Nose``: our head centre
                lies between the crown and the face, about 10 cm below the crown
``l_shoulder``  ``LShoulder`` (the person's left, as ours)
``r_shoulder``  ``RShoulder``
``l_elbow``     ``LElbow``
``r_elbow``     ``RElbow``
``l_wrist``     ``LWrist``
``r_wrist``     ``RWrist``
==============  =================================================================

Our torso centre has no Pose2Sim counterpart (it sits between the neck and the hips, at a height
the two models define differently) and is left out. Row ``k`` of the TRC is frame ``k`` of the
sequence.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES
from services.io.trc import TrcData, result_tracks

FloatArray = NDArray[np.float64]

POSE2SIM_MARKERS: dict[str, tuple[str, ...]] = {
    "head": ("Head", "Nose"),
    "l_shoulder": ("LShoulder",),
    "r_shoulder": ("RShoulder",),
    "l_elbow": ("LElbow",),
    "r_elbow": ("RElbow",),
    "l_wrist": ("LWrist",),
    "r_wrist": ("RWrist",),
}
"""Our joint -> the Pose2Sim markers whose mean stands for it (the module docstring says why)."""


def reference_joints(trc: TrcData, markers: Mapping[str, tuple[str, ...]] = POSE2SIM_MARKERS) -> FloatArray:
    """The TRC's stand-ins for our joints, ``(F, 8, 3)`` metres; NaN for joints without one (the torso).

    Raises
    ------
    KeyError
        If the TRC lacks a marker the mapping names.
    """
    out = np.full((trc.points.shape[0], len(JOINT_NAMES), 3), np.nan)
    for j, name in enumerate(JOINT_NAMES):
        if name in markers:
            out[:, j] = np.mean([trc.marker(m) for m in markers[name]], axis=0)
    return out


def reference_distances(
    result_doc: Mapping[str, Any], trc: TrcData, markers: Mapping[str, tuple[str, ...]] = POSE2SIM_MARKERS
) -> dict[str, Any]:
    """Per joint, the median and 90th percentile distance (cm) of a result's answers to the TRC's markers.

    Per frame the answer nearest the reference (by the mean over the mapped joints) is compared, so
    a false answer elsewhere in the room (a person in the background) does not count; frames where
    no answer is within 1 m of the reference are counted as ``missed``.

    Returns
    -------
    dict
        ``joints``: per mapped joint ``median_cm``, ``p90_cm``, ``n``; ``frames`` (with a reference),
        ``answered``, ``missed``, ``other_answers`` (answers besides the compared one), ``markers``
        (the mapping used).
    """
    frames, tracks, _ = result_tracks(result_doc)
    ref = reference_joints(trc, markers)
    used = [j for j, n in enumerate(JOINT_NAMES) if n in markers]
    dists: dict[str, list[float]] = {JOINT_NAMES[j]: [] for j in used}
    answered = missed = others = n_ref = 0
    for k, index in enumerate(frames):
        if index < 0 or index >= ref.shape[0] or not np.isfinite(ref[index][used]).all():
            continue
        n_ref += 1
        r = ref[index]
        cands = [t[k] for t in tracks.values() if np.isfinite(t[k]).all()]
        if not cands:
            missed += 1
            continue
        gaps = [float(np.linalg.norm(c[used] - r[used], axis=-1).mean()) for c in cands]
        best = int(np.argmin(gaps))
        others += len(cands) - 1
        if gaps[best] > 1.0:
            missed += 1
            continue
        answered += 1
        for j in used:
            dists[JOINT_NAMES[j]].append(100.0 * float(np.linalg.norm(cands[best][j] - r[j])))
    joints = {
        name: {
            "median_cm": float(np.median(v)) if v else None,
            "p90_cm": float(np.percentile(v, 90)) if v else None,
            "n": len(v),
        }
        for name, v in dists.items()
    }
    return {
        "joints": joints,
        "frames": n_ref,
        "answered": answered,
        "missed": missed,
        "other_answers": others,
        "markers": {k: list(v) for k, v in markers.items()},
    }
