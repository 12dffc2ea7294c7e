"""The exemplar library's file format: a ``.ptlib`` folder of arrays, a header and a content hash.

File format (version 1)
-----------------------
A library is one folder (conventionally named ``*.ptlib``) holding ``header.json`` and one ``.npy``
file per array, so that every array can be memory-mapped with ``np.load(path, mmap_mode="r")``::

    header.json          {"format": "posetrellis-exemplar-library", "format_version": 1,
                          "params": {...}, "content_hash": "<sha256>", "counts": {...},
                          "elevation_sets": [{"elevation_deg", "thresholds_px", "training", ...}],
                          "arrays": {"<name>": {"dtype", "shape"}}, "build": {...}}
    grid_configs.npy     (n_configs, 12) uint8: state indices of angles 1..12 per body configuration
    state_values.npy     (13, max_states) float64, radians, NaN padded: the angle states
    e<k>_tpl_ptr.npy     (N + 1,) int64   exemplar k's template is e<k>_tpl_pts[ptr[k]:ptr[k + 1]]
    e<k>_tpl_pts.npy     (M, 2) int16     silhouette contour points (dx, dy), pixels, relative to the
                                          exemplar's reference point (the torso centre)
    e<k>_ex_ref.npy      (N, 2) int16     the reference point within the exemplar's bounding box
    e<k>_ex_pose.npy     (N,) int64       the pose id whose silhouette the exemplar is
    e<k>_member_ptr.npy  (N + 1,) int64   exemplar k groups poses e<k>_members[ptr[k]:ptr[k + 1]]
    e<k>_members.npy     (P,) int64       pose ids (every pose exactly once per elevation set)
    e<k>_pose_exemplar.npy (P,) int32     the exemplar of each pose
    e<k>_level_ptr.npy   (5,) int64       tree nodes of level l are level_ptr[l]:level_ptr[l + 1]
    e<k>_node_tpl.npy    (n_nodes,) int64 the exemplar whose template a node matches with
    e<k>_child_ptr.npy   (n_nodes + 1,) int64, e<k>_children.npy: children (node ids) of each node

A pose id ``p`` is heading state ``p // n_configs`` and body configuration ``p % n_configs``
(:class:`services.hypotheses.grid.PoseGrid`). Leaves (level 3) are the exemplars in order.

``content_hash`` is the SHA-256 of the parameters, every array (name, dtype, shape, bytes) and,
from format version 2 on, each elevation set's ``thresholds_px`` rounded to 1e-4 px (the thresholds decide which
matches a library returns, so a library whose thresholds `posetrellis fit thresholds` retrained is
another library with another id). It identifies the library (its first 16 hex digits are the
library id) and does not cover the header's other sections (training statistics, ``build``
timings and machine). Version 1 libraries (hash without thresholds) are still read and verified. A
library is written to a temporary folder and renamed, so a reader never sees a half-written one.

This module reads and writes documents and arrays only; :func:`services.hypotheses.load_library`
turns them into a :class:`services.hypotheses.Library`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.io.files import FormatError, read_json, write_json

FORMAT = "posetrellis-exemplar-library"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)
"""Format versions this program reads: 1 differs from 2 only in that its hash covers no thresholds."""

SET_ARRAYS = (
    "tpl_ptr",
    "tpl_pts",
    "ex_ref",
    "ex_pose",
    "member_ptr",
    "members",
    "pose_exemplar",
    "level_ptr",
    "node_tpl",
    "child_ptr",
    "children",
)
"""The arrays of each elevation set, stored as ``e<k>_<name>.npy``."""

Arrays = dict[str, NDArray[Any]]


def content_hash(params: dict[str, Any], arrays: Arrays, thresholds: list[list[float]] | None = None) -> str:
    """SHA-256 over the parameters (canonical JSON), every array (name, dtype, shape, C-order bytes) and
    the thresholds (pixels, one list per elevation set; ``None`` for the version 1 hash, which has none)."""
    h = hashlib.sha256()
    h.update(json.dumps(params, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\n{name}:{a.dtype.str}:{list(a.shape)}\n".encode())
        h.update(a.reshape(-1).view(np.uint8).data)
    if thresholds is not None:
        # rounded to 1e-4 px: thresholds are statistics that differ by about 1e-9 between local and
        # distributed builds of the same parameters, which must keep one hash
        h.update(b"\nthresholds:" + ";".join(",".join(f"{float(t):.4f}" for t in ts) for ts in thresholds).encode())
    return h.hexdigest()


def header_hash(header: dict[str, Any], arrays: Arrays) -> str:
    """The content hash that ``header`` should carry for these arrays, by its format version."""
    if header.get("format_version") == 1:
        return content_hash(header["params"], arrays)
    return content_hash(header["params"], arrays, [s["thresholds_px"] for s in header["elevation_sets"]])


def rehashed(header: dict[str, Any], arrays: Arrays) -> dict[str, Any]:
    """``header`` at the current format version with the content hash of its arrays and thresholds.

    For a header whose thresholds changed (``posetrellis fit thresholds``): the result is another library.
    """
    out = dict(header, format_version=FORMAT_VERSION)
    out["content_hash"] = header_hash(out, arrays)
    return out


def pack_arrays(grid_configs: NDArray[np.uint8], state_values: NDArray[np.float64], sets: list[Arrays]) -> Arrays:
    """The file's arrays by name: the grid's, then each elevation set's :data:`SET_ARRAYS` as ``e<k>_<name>``."""
    arrays: Arrays = {"grid_configs": grid_configs, "state_values": state_values}
    for k, s in enumerate(sets):
        for name in SET_ARRAYS:
            arrays[f"e{k}_{name}"] = s[name]
    return arrays


def set_arrays(arrays: Arrays, k: int) -> Arrays:
    """Elevation set ``k``'s arrays (the inverse of :func:`pack_arrays`), by their names in :data:`SET_ARRAYS`."""
    missing = [f"e{k}_{name}" for name in SET_ARRAYS if f"e{k}_{name}" not in arrays]
    if missing:
        raise FormatError(f"the library lacks the arrays {', '.join(missing)}")
    return {name: arrays[f"e{k}_{name}"] for name in SET_ARRAYS}


def make_header(
    params: dict[str, Any], arrays: Arrays, counts: dict[str, int], elevation_sets: list[dict[str, Any]]
) -> dict[str, Any]:
    """The header of a library of these parameters and arrays: format, content hash, array index."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "params": params,
        "content_hash": content_hash(params, arrays, [s["thresholds_px"] for s in elevation_sets]),
        "counts": counts,
        "elevation_sets": elevation_sets,
        "arrays": {k: {"dtype": np.ascontiguousarray(a).dtype.str, "shape": list(a.shape)} for k, a in arrays.items()},
    }


def save_library(path: str | os.PathLike[str], header: dict[str, Any], arrays: Arrays) -> Path:
    """Write a library folder atomically (temporary folder beside it, then a rename).

    An existing library at ``path`` is replaced only after the new one is complete.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        for name, a in arrays.items():
            with open(tmp / f"{name}.npy", "wb") as fh:
                np.save(fh, np.ascontiguousarray(a), allow_pickle=False)
                fh.flush()
                os.fsync(fh.fileno())
        write_json(tmp / "header.json", header)
        old = None
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.replace(target, old)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(tmp)
        raise
    return target


def read_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``header.json`` of a library folder, checked for format and version.

    Raises
    ------
    FileNotFoundError
        When there is no folder at ``path``.
    services.io.files.FormatError
        When it holds no library or one of another format version.
    """
    p = Path(path)
    if not p.is_dir():
        raise FileNotFoundError(f"{p}: no library folder (build one with `posetrellis library build`)")
    header = read_json(p / "header.json")
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise FormatError(f"{p}: not a posetrellis exemplar library (header.json has no format {FORMAT!r})")
    if header.get("format_version") not in READ_VERSIONS:
        raise FormatError(
            f"{p}: library format version {header.get('format_version')!r}, this program reads "
            f"{', '.join(map(str, READ_VERSIONS))}; "
            "rebuild it with `posetrellis library build`"
        )
    return header


def read_arrays(
    path: str | os.PathLike[str], header: dict[str, Any], mmap: bool = True, verify: bool = False
) -> Arrays:
    """Every array the header lists, checked against its dtype and shape.

    Parameters
    ----------
    path : the library folder
    header : its header (:func:`read_header`)
    mmap : bool
        Memory-map the arrays (read-only) instead of reading them.
    verify : bool
        Recompute the content hash and compare (reads every byte).

    Raises
    ------
    services.io.files.FormatError
        When an array file is missing or differs from the header, or (with ``verify``) the content
        does not match the hash.
    """
    p = Path(path)
    arrays: Arrays = {}
    for name, meta in header["arrays"].items():
        f = p / f"{name}.npy"
        if not f.is_file():
            raise FormatError(f"{p}: array file {f.name} is missing")
        a = np.load(f, mmap_mode="r" if mmap else None, allow_pickle=False)
        if a.dtype.str != meta["dtype"] or list(a.shape) != list(meta["shape"]):
            raise FormatError(f"{p}: {f.name} has {a.dtype.str} {list(a.shape)}, header says {meta}")
        arrays[name] = a
    if verify:
        got = header_hash(header, arrays)
        if got != header["content_hash"]:
            raise FormatError(f"{p}: content hash {got[:16]} does not match the header's {header['content_hash'][:16]}")
    return arrays
