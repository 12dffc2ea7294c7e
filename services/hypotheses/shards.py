"""A library build's shard folder on disk: its layout, what is done, and one unit of work per call.

The folder of a build of ``params`` into ``out`` is ``<out>.shards/<params hash>/``
(:func:`shard_dir`)::

    build.json              {"params": {...}, "n_poses": P}: written once, atomically, by whoever
                            starts the build (:func:`prepare_folder`); every step reads the build's
                            parameters from here (:func:`read_build`)
    shard-<i>.npz           shard i (:func:`services.hypotheses.build.build_shard`)
    merge-e<k>-l<l>-<g>.npz group g of level l of elevation set k's tree merge
    failed-<kind>-<i>.txt   left by a Celery unit that failed for good (:mod:`services.jobs.library`)

A node file (shard or merged group) is an ``.npz`` of the arrays
:data:`services.hypotheses.build.SHARD_KEYS` (:func:`shard_to_bytes`); it is written under a
temporary name and renamed, so a file that is there is complete and its unit is done
(:func:`node_ok`). :func:`write_shard`, :func:`write_merge` and :func:`write_library` each do one
unit unless its file is there already: the local process pool (:mod:`services.hypotheses.pool`)
and the Celery tasks (:mod:`services.jobs.library`) call them with nothing but the folder and an
index, and an interrupted build resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses.build import (
    SHARD_KEYS,
    BuildPlan,
    build_shard,
    make_grid,
    merge_final,
    merge_group,
    params_hash,
    plan_build,
    shard_name,
)
from services.hypotheses.grid import PoseGrid
from services.hypotheses.library import LibraryParams
from services.io.files import FormatError, atomic_write_bytes, read_json, write_json
from services.io.library import save_library

BUILD_DOC = "build.json"
"""In the shard folder: the parameters and pose count of its build (every step reads them there)."""

_NODE_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError, EOFError, zipfile.BadZipFile)


def shard_to_bytes(shard: dict[str, NDArray[Any]]) -> bytes:
    """A shard (or merged group) as ``.npz`` bytes."""
    buf = io.BytesIO()
    named: dict[str, Any] = {k: shard[k] for k in SHARD_KEYS}
    np.savez(buf, **named)
    return buf.getvalue()


def shard_from_bytes(data: bytes) -> dict[str, NDArray[Any]]:
    """Read :func:`shard_to_bytes`; raises ``ValueError`` when incomplete."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        missing = [k for k in SHARD_KEYS if k not in z]
        if missing:
            raise ValueError(f"shard lacks {', '.join(missing)}")
        return {k: np.array(z[k]) for k in SHARD_KEYS}


def shard_dir(out: str | os.PathLike[str], params: LibraryParams) -> Path:
    """Where a build of ``params`` into ``out`` keeps its shards and merged groups.

    For a build on several machines this must be storage that every worker reaches under the same
    path (a shared filesystem), as must ``out``.
    """
    o = Path(out)
    return o.with_name(o.name + ".shards") / params_hash(params)


def node_path(folder: str | os.PathLike[str], name: str) -> Path:
    """The file of a shard or merged group (``shard_name`` / ``MergeSpec.name``) in the shard folder."""
    return Path(folder) / f"{name}.npz"


def node_ok(path: str | os.PathLike[str]) -> bool:
    """True when a complete node file is at ``path`` (a readable ``.npz`` holding every shard array).

    Files are written atomically, so anything else (absent, truncated, foreign) is built again.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            return isinstance(z, np.lib.npyio.NpzFile) and all(k in z.files for k in SHARD_KEYS)
    except _NODE_ERRORS:
        return False


def _load_node(folder: str | os.PathLike[str], name: str) -> dict[str, NDArray[Any]]:
    path = node_path(folder, name)
    try:
        return shard_from_bytes(path.read_bytes())
    except _NODE_ERRORS:
        raise RuntimeError(f"{path} is missing or unreadable: its unit of work has not run") from None


def prepare_folder(params: LibraryParams, folder: str | os.PathLike[str], n_poses: int) -> BuildPlan:
    """Create the shard folder with its ``build.json`` (or check the one there) and return the plan.

    The client of a build calls this once; the steps then take only the folder.
    """
    f = Path(folder)
    doc = {"params": params.to_dict(), "n_poses": int(n_poses)}
    path = f / BUILD_DOC
    if path.exists():
        if read_json(path) != doc:
            raise ValueError(f"{f} holds the shards of another build (its {BUILD_DOC} differs); remove it")
    else:
        f.mkdir(parents=True, exist_ok=True)
        write_json(path, doc)
    return plan_build(params, n_poses)


def read_build(folder: str | os.PathLike[str], expect: LibraryParams | None = None) -> tuple[LibraryParams, BuildPlan]:
    """The parameters and plan of the build whose shard folder this is (:func:`prepare_folder` wrote them).

    Raises ``ValueError`` when the folder was not prepared, or (with ``expect``) holds the shards of
    a build of other parameters.
    """
    path = Path(folder) / BUILD_DOC
    try:
        doc = read_json(path)
        params = LibraryParams.from_dict(doc["params"])
        n_poses = int(doc["n_poses"])
    except (FormatError, KeyError, TypeError) as exc:
        raise ValueError(f"{folder} is no prepared shard folder: {exc}") from None
    if expect is not None and params != expect:
        raise ValueError(f"{folder} holds the shards of another build than these parameters")
    return params, plan_build(params, n_poses)


def write_shard(folder: str | os.PathLike[str], index: int, grid: PoseGrid | None = None) -> bool:
    """Build shard ``index`` of the folder's build into it unless it is there already.

    Idempotent (a repeated call changes nothing), so a task queue may deliver it twice.

    Parameters
    ----------
    folder : a shard folder (:func:`prepare_folder`)
    index : int
        The shard (``BuildPlan.shards``).
    grid : PoseGrid, optional
        The pose grid of the build's parameters, when the caller has it (default: enumerated here).

    Returns
    -------
    bool
        True when this call built it.
    """
    path = node_path(folder, shard_name(index))
    if node_ok(path):
        return False
    params, plan = read_build(folder)
    if not 0 <= index < len(plan.shards):
        raise ValueError(f"shard index must be in 0..{len(plan.shards) - 1} for these parameters, got {index}")
    g = grid if grid is not None else make_grid(params)
    atomic_write_bytes(path, shard_to_bytes(build_shard(params, g, plan.shards[index])))
    return True


def write_merge(folder: str | os.PathLike[str], index: int) -> bool:
    """Merge group ``index`` of the folder's build (its inputs must be there) unless it is there already.

    Idempotent, like :func:`write_shard`. Returns True when this call merged it.
    """
    params, plan = read_build(folder)
    if not 0 <= index < len(plan.merges):
        raise ValueError(f"merge index must be in 0..{len(plan.merges) - 1} for these parameters, got {index}")
    spec = plan.merges[index]
    path = node_path(folder, spec.name)
    if node_ok(path):
        return False
    inputs = [_load_node(folder, n) for n in spec.inputs]
    atomic_write_bytes(path, shard_to_bytes(merge_group(params, spec, inputs)))
    return True


def write_library(
    folder: str | os.PathLike[str],
    out: str | os.PathLike[str],
    build: dict[str, Any] | None = None,
    keep_shards: bool = False,
    grid: PoseGrid | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The final merge from the top-level nodes in the folder; writes the library to ``out`` atomically
    and then (unless ``keep_shards``) removes the shard folder.

    Parameters
    ----------
    build : dict, optional
        Goes into the header's ``build`` section (with this step's seconds, ``seconds_merge``; a
        ``seconds_before_merge`` entry becomes ``seconds_total`` with them).
    grid : PoseGrid, optional
        As for :func:`write_shard`.

    Returns
    -------
    dict
        The library's header.
    """
    params, plan = read_build(folder)
    g = grid if grid is not None else make_grid(params)
    tops = [[_load_node(folder, n) for n in f] for f in plan.finals]
    t0 = time.perf_counter()
    header, arrays = merge_final(params, g, tops, progress=progress)
    b = dict(build or {})
    seconds = time.perf_counter() - t0
    b["seconds_merge"] = round(seconds, 2)
    # the wall time of the whole build, when the caller says how long it took up to here
    before = b.pop("seconds_before_merge", None)
    if before is not None:
        b["seconds_total"] = round(float(before) + seconds, 2)
    header["build"] = b
    save_library(out, header, arrays)
    if not keep_shards:
        f = Path(folder)
        shutil.rmtree(f, ignore_errors=True)
        with contextlib.suppress(OSError):
            f.parent.rmdir()
    return header
