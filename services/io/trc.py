"""OpenSim / Pose2Sim ``.trc`` marker files.

Layout (tab-separated)::

    PathFileType  4  (X/Y/Z)  name.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    60        60          100        21          m      60            0                   100
    Frame#  Time  RHip      RKnee ...
                  X1 Y1 Z1  X2 Y2 Z2 ...
    1       0.0166  x y z   x y z ...

An empty line may follow the column header (OpenSim writes one). Empty fields are missing
values (NaN). Units ``m``, ``mm`` or ``cm`` are converted to metres.

Pose2Sim writes its TRC files with y up: its triangulation works in the calibration's world
frame (z up) and ``zup2yup`` then reorders each marker's columns ``X->Y, Y->Z, Z->X``, i.e. the
file holds ``(Y, Z, X)`` of the world point. :func:`pose2sim_yup_to_zup` undoes that
(``read_trc(..., z_up=True)``); projecting the demo's markers through its calibration with and
without it (``tests/services/calibration/test_convert.py``) shows which one lands on the person.

:func:`write_result_trc` writes a job's result the same way (y up as Pose2Sim and OpenSim expect,
:func:`zup_to_pose2sim_yup`), so that ``read_trc(path, z_up=True)`` gives back our world frame.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import JOINT_NAMES
from services.io.files import FormatError

FloatArray = NDArray[np.float64]

_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


@dataclass(frozen=True)
class TrcData:
    """Markers read from a ``.trc`` file.

    Attributes
    ----------
    markers : tuple of str
        Marker names, M of them.
    frames : (F,) int array
        Frame numbers as written in the file (Pose2Sim starts at 0 or 1 depending on the version).
    times : (F,) float array, seconds
    points : (F, M, 3) float array, metres
        Marker positions; NaN where missing. In the file's axes, or the calibration's z-up world
        frame when read with ``z_up=True``.
    data_rate : float or None
        ``DataRate`` of the header in Hz, ``None`` if absent.
    units : str
        The file's unit (``m``, ``mm`` or ``cm``) before conversion to metres.
    """

    markers: tuple[str, ...]
    frames: NDArray[np.int64]
    times: FloatArray
    points: FloatArray
    data_rate: float | None
    units: str

    def marker(self, name: str) -> FloatArray:
        """(F, 3) float array, metres: the track of one marker."""
        try:
            return self.points[:, self.markers.index(name)]
        except ValueError:
            raise KeyError(f"no marker named {name!r}; markers are {', '.join(self.markers)}") from None


def pose2sim_yup_to_zup(points: ArrayLike) -> FloatArray:
    """Pose2Sim's y-up TRC axes to the z-up world frame of its calibration.

    Pose2Sim writes ``(X', Y', Z') = (Y, Z, X)`` of a world point ``(X, Y, Z)``; this returns
    ``(X, Y, Z) = (Z', X', Y')``. A proper rotation (a cyclic permutation), so handedness is kept.

    Parameters
    ----------
    points : (..., 3) float array
    """
    return _columns(points, [2, 0, 1])


def _columns(points: ArrayLike, order: list[int]) -> FloatArray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {arr.shape}")
    return arr[..., order].copy()


def zup_to_pose2sim_yup(points: ArrayLike) -> FloatArray:
    """The z-up world frame to Pose2Sim's y-up TRC axes: ``(X', Y', Z') = (Y, Z, X)``, the inverse of
    :func:`pose2sim_yup_to_zup`.

    Parameters
    ----------
    points : (..., 3) float array
    """
    return _columns(points, [1, 2, 0])


def format_trc(
    points: ArrayLike,
    markers: tuple[str, ...],
    frames: ArrayLike,
    rate: float,
    name: str = "result.trc",
) -> str:
    """The text of a ``.trc`` file in metres (the module docstring's layout, Pose2Sim's header).

    Parameters
    ----------
    points : (F, M, 3) float array, metres, in the file's axes; NaN is written as empty fields
    markers : M marker names (no tabs)
    frames : (F,) int array, the ``Frame#`` column; ``Time`` is ``frame / rate``
    rate : float, Hz
    name : str, the file name written into the first line
    """
    P = np.asarray(points, dtype=np.float64)
    idx = np.asarray(frames)
    if P.ndim != 3 or P.shape[1:] != (len(markers), 3):
        raise ValueError(f"points must have shape (F, {len(markers)}, 3), got {P.shape}")
    if idx.shape != (P.shape[0],):
        raise ValueError(f"frames must have shape ({P.shape[0]},), got {idx.shape}")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    if any("\t" in m or not m.strip() for m in markers):
        raise ValueError("marker names must be non-empty and hold no tabs")
    n = P.shape[0]
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:g}\t{rate:g}\t{n}\t{len(markers)}\tm\t{rate:g}\t{int(idx[0]) if n else 0}\t{n}",
        "Frame#\tTime\t" + "\t\t\t".join(markers) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(markers))),
        "",
    ]
    for f in range(n):
        vals = ["" if not np.isfinite(v) else f"{v:.6f}" for v in P[f].ravel()]
        lines.append("\t".join([str(int(idx[f])), f"{int(idx[f]) / rate:.6f}", *vals]))
    return "\n".join(lines) + "\n"


def result_tracks(
    result_doc: Mapping[str, Any], smoothed: bool = False
) -> tuple[NDArray[np.int64], dict[int, FloatArray], float]:
    """Every person's 8 joints per frame of a result document (``posetrellis run --out``).

    Returns
    -------
    frames : (F,) int array, the result's frame indices
    tracks : dict person id -> (F, 8, 3) float array, metres, world frame; NaN where the person has
        no answer with a pose in a frame
    fps : float, the sequence's frame rate

    Raises
    ------
    ValueError
        If the document is not a result document or holds no pose at all (a job run without a library).
    """
    if not isinstance(result_doc, Mapping) or not isinstance(result_doc.get("frames"), list):
        raise ValueError("not a result document: it needs a 'frames' list (posetrellis run --out RESULT.json)")
    try:
        fps = float(result_doc["sequence"]["fps"])
    except (KeyError, TypeError, ValueError):
        raise ValueError("not a result document: it needs sequence.fps") from None
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"the result's sequence.fps must be positive, got {fps!r}")
    frames = np.array([int(f["index"]) for f in result_doc["frames"]], dtype=np.int64)
    tracks: dict[int, FloatArray] = {}
    for k, frame in enumerate(result_doc["frames"]):
        for person in frame.get("people") or ():
            answer = person.get("smoothed") if smoothed else person
            joints = None if answer is None else answer.get("joints")
            if joints is None:
                continue
            pid = int(person["id"])
            if pid not in tracks:
                tracks[pid] = np.full((len(frames), len(JOINT_NAMES), 3), np.nan)
            try:
                tracks[pid][k] = [joints[n] for n in JOINT_NAMES]
            except (KeyError, TypeError, ValueError):
                raise ValueError(
                    f"frame {frame['index']}, person {pid}: joints must name {', '.join(JOINT_NAMES)} with 3 "
                    "coordinates each"
                ) from None
    if not tracks:
        what = "smoothed poses" if smoothed else "poses"
        raise ValueError(f"the result holds no {what} (a job without --library finds and tracks people only)")
    return frames, dict(sorted(tracks.items())), fps


def write_result_trc(result_doc: dict[str, Any], *, smoothed: bool = False, name: str = "result.trc") -> str:
    """A job's result as the text of an OpenSim / Pose2Sim ``.trc`` file.

    Our 8 joints (:data:`services.body.model.JOINT_NAMES`) are the markers, named as they are when
    the result holds one person and ``p<id>_<joint>`` for each person when it holds several; metres;
    y up in Pose2Sim's axes (:func:`zup_to_pose2sim_yup`: the file's ``(X, Y, Z)`` are the world's
    ``(y, z, x)``); ``Frame#`` is the sequence's frame index and ``Time`` is ``index / fps``; a frame
    without an answer for a person leaves that person's fields empty. ``read_trc(path, z_up=True)``
    gives back the joints in the world frame.

    Parameters
    ----------
    result_doc : dict, the result document (docs/formats.md)
    smoothed : bool, write the temporal configurations' smoothed answers instead of the on-line ones
    name : str, the file name written into the header

    Raises
    ------
    ValueError
        If it is not a result document or holds no pose.
    """
    frames, tracks, fps = result_tracks(result_doc, smoothed)
    if len(tracks) == 1:
        markers = JOINT_NAMES
    else:
        markers = tuple(f"p{pid}_{j}" for pid in tracks for j in JOINT_NAMES)
    points = np.concatenate([zup_to_pose2sim_yup(t) for t in tracks.values()], axis=1)
    return format_trc(points, markers, frames, fps, name)


def _float(field: str, where: str) -> float:
    field = field.strip()
    if not field:
        return float("nan")
    try:
        return float(field)
    except ValueError:
        raise FormatError(f"{where}: {field!r} is not a number") from None


def parse_trc(text: str, *, z_up: bool = False, source: str = "TRC") -> TrcData:
    """Parse the text of a ``.trc`` file (see the module docstring for the layout).

    Parameters
    ----------
    text : str
    z_up : bool
        Convert Pose2Sim's y-up axes to the z-up world frame (:func:`pose2sim_yup_to_zup`).
    source : str
        Name used in error messages.

    Raises
    ------
    FormatError
        Naming the line and the problem: a short header, unknown units, marker count or row
        length not matching the header, a non-numeric field.
    """
    lines = text.splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FormatError(f"{source}: not a TRC file (expected a 'PathFileType' line and a 5-line header)")
    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    header = dict(zip(keys, values, strict=False))
    for key in ("NumFrames", "NumMarkers", "Units"):
        if key not in header:
            raise FormatError(f"{source}: line 2 has no {key} column")
    units = header["Units"]
    if units not in _UNITS:
        raise FormatError(f"{source}: Units {units!r} not supported (expected m, mm or cm)")
    try:
        n_frames, n_markers = int(header["NumFrames"]), int(header["NumMarkers"])
    except ValueError:
        raise FormatError(
            f"{source}: NumFrames and NumMarkers must be integers, got {header['NumFrames']!r} and "
            f"{header['NumMarkers']!r}"
        ) from None
    data_rate = None
    if header.get("DataRate"):
        data_rate = _float(header["DataRate"], f"{source}: DataRate")
    columns = lines[3].split("\t")
    if len(columns) < 2 or columns[0].strip() != "Frame#":
        raise FormatError(f"{source}: line 4 must start with 'Frame#' and 'Time'")
    markers = tuple(c.strip() for c in columns[2:] if c.strip())
    if len(markers) != n_markers:
        raise FormatError(f"{source}: header says {n_markers} markers, line 4 names {len(markers)}")
    if len(set(markers)) != len(markers):
        raise FormatError(f"{source}: marker names repeat in line 4")
    width = 2 + 3 * n_markers
    frames: list[int] = []
    times: list[float] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        fields = line.split("\t")
        extra = [f for f in fields[width:] if f.strip()]
        if extra:
            raise FormatError(f"{source}: line {lineno} has {len(fields)} fields, expected {width}")
        fields = fields[:width] + [""] * (width - len(fields))
        where = f"{source}: line {lineno}"
        frame = _float(fields[0], where)
        if not np.isfinite(frame) or frame != round(frame):
            raise FormatError(f"{where}: frame number {fields[0]!r} is not an integer")
        frames.append(int(frame))
        times.append(_float(fields[1], where))
        rows.append([_float(f, where) for f in fields[2:]])
    if len(rows) != n_frames:
        raise FormatError(f"{source}: header says {n_frames} frames, the file has {len(rows)} rows")
    points = np.array(rows, dtype=np.float64).reshape(len(rows), n_markers, 3) * _UNITS[units]
    if z_up:
        points = pose2sim_yup_to_zup(points)
    return TrcData(
        markers=markers,
        frames=np.array(frames, dtype=np.int64),
        times=np.array(times, dtype=np.float64),
        points=points,
        data_rate=data_rate,
        units=units,
    )


def read_trc(path: str | os.PathLike[str], *, z_up: bool = False) -> TrcData:
    """Read a ``.trc`` file (see :func:`parse_trc`).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    FormatError
        With the file name and the first problem found.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such file") from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"{p}: not UTF-8 text ({exc.reason})") from None
    return parse_trc(text, z_up=z_up, source=str(p))
