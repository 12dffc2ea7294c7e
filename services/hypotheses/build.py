"""Building an exemplar library: independent shards, then one merge.

1. :func:`plan_shards` cuts the pose ids of each elevation set into ranges of
   ``params.shard_poses``. The cut depends only on the parameters, never on the number of workers,
   so any way of running the shards gives the same library.
2. :func:`build_shard` renders its poses' silhouettes, merges identical ones, and clusters the rest
   by chamfer similarity (leader clustering, :mod:`services.hypotheses.cluster`). It returns
   plain arrays (:func:`shard_to_bytes` / :func:`shard_from_bytes` for storage or a task queue).
3. :func:`merge_shards` takes every shard of the build in order and, per elevation set, clusters
   the shards' exemplars once more (silhouettes alike across shards), builds the template tree,
   and trains the thresholds (:mod:`services.hypotheses.training`).

:func:`build_library` runs it all locally: shards in a process pool, each written atomically
to ``<out>.shards/<params hash>/`` and skipped when already there (so an interrupted build resumes),
a progress bar, then the merge and an atomic write of the library folder.

An exemplar's members were within ``exemplar_tau_px`` of their shard leader, which is within
``exemplar_tau_px`` of the final leader; the chamfer distance is no metric, so this bounds the
member-to-exemplar distance only loosely (in practice below 2.5 times ``exemplar_tau_px``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import math
import multiprocessing
import os
import platform
import shutil
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses.chamfer import leader_clusters, quantised_dts
from services.hypotheses.cluster import block_descriptors, nearest_neighbours, pca, project
from services.hypotheses.grid import PoseGrid, body_configurations
from services.hypotheses.library import (
    FORMAT,
    FORMAT_VERSION,
    Library,
    LibraryParams,
    assemble,
    content_hash,
    library_arrays,
    save_library,
)
from services.hypotheses.raster import SilhouetteRenderer, contour_points
from services.hypotheses.tree import auto_branching, build_tree
from services.io.files import atomic_write_bytes

IntArray = NDArray[np.int64]

SHARD_KEYS = ("ex_pose", "member_ptr", "members", "tpl_ptr", "tpl_pts")


def params_hash(params: LibraryParams) -> str:
    """First 16 hex digits of the SHA-256 of the parameters' canonical JSON."""
    doc = json.dumps(params.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


_GRIDS: dict[str, PoseGrid] = {}


def make_grid(params: LibraryParams) -> PoseGrid:
    """The pose grid of the parameters (enumerated once per process)."""
    key = params_hash(params)
    if key not in _GRIDS:
        states = params.angle_states()
        cfg = body_configurations(states, tolerance=params.collision_tolerance)
        if cfg.states is None:
            raise RuntimeError("body configurations were not materialised")
        _GRIDS.clear()
        _GRIDS[key] = PoseGrid(states=tuple(states), configs=cfg.states)
    return _GRIDS[key]


def count_poses(params: LibraryParams) -> dict[str, int]:
    """Enumerate and prune the full grid without holding it: the counts of every step."""
    cfg = body_configurations(params.angle_states(), tolerance=params.collision_tolerance, materialise=False)
    n_phi = len(params.angle_states()[0])
    c = dict(cfg.counts)
    c["headings"] = n_phi
    c["grid"] = c["grid_without_phi"] * n_phi
    c["plausible"] = c["plausible_without_phi"] * n_phi
    c["valid"] = c["valid_without_phi"] * n_phi
    return c


@dataclass(frozen=True)
class ShardSpec:
    """One unit of work: the pose ids ``start:stop`` of elevation set ``elevation_index``."""

    index: int
    elevation_index: int
    start: int
    stop: int


def plan_shards(params: LibraryParams, n_poses: int) -> list[ShardSpec]:
    """All shards of a build, elevation set by elevation set, in pose-id order."""
    out: list[ShardSpec] = []
    for e in range(len(params.elevations_deg)):
        for start in range(0, n_poses, params.shard_poses):
            out.append(ShardSpec(len(out), e, start, min(start + params.shard_poses, n_poses)))
    return out


def _csr(groups: IntArray, values: IntArray, n_groups: int) -> tuple[IntArray, IntArray]:
    order = np.lexsort((values, groups))
    counts = np.bincount(groups, minlength=n_groups)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), values[order].astype(np.int64)


def _cluster(
    ptr: IntArray, pts: NDArray[np.int16], params: LibraryParams, elevation_index: int, seed: int
) -> tuple[IntArray, NDArray[np.uint8], NDArray[np.float32]]:
    """Leader clustering of templates; returns each one's leader, their distance images and descriptors."""
    view = params.view(elevation_index)
    n = len(ptr) - 1
    ids = np.arange(n, dtype=np.int64)
    dts = quantised_dts(ptr, pts, ids, view.cx, view.cy, view.width, view.height, params.cluster_dt_cap_px)
    desc = block_descriptors(dts, params.descriptor_block)
    mean, axes = pca(desc, params.pca_dims, seed)
    Y = project(desc, mean, axes)
    knn = nearest_neighbours(Y, params.knn)
    leader = leader_clusters(ids, knn, dts, ptr, pts, view.cx, view.cy, params.exemplar_tau_px)
    return leader, dts, Y


def unique_rows(rows: NDArray[np.uint8]) -> tuple[IntArray, IntArray]:
    """Distinct rows of a byte matrix, in order of first occurrence.

    Returns
    -------
    first : (U,) int64
        The row index of each distinct row's first occurrence, increasing.
    item : (N,) int64
        For each row, the index (into ``first``) of the distinct row it equals.
    """
    n = rows.shape[0]
    data = np.ascontiguousarray(rows)
    # a 64-bit digest of each row; rows are compared in full afterwards, so a collision cannot merge them
    h = np.array(
        [int.from_bytes(hashlib.blake2b(data[i].tobytes(), digest_size=8).digest(), "little") for i in range(n)],
        dtype=np.uint64,
    )
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if not np.array_equal(rows, rows[first[inverse]]):
        _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order].astype(np.int64), rank[inverse].astype(np.int64)


def build_shard(params: LibraryParams, grid: PoseGrid, spec: ShardSpec) -> dict[str, NDArray[Any]]:
    """Render and cluster one shard's poses.

    Returns
    -------
    dict of arrays
        ``ex_pose (E,)`` each exemplar's pose id; ``member_ptr (E + 1,)``, ``members`` the pose ids it
        groups; ``tpl_ptr (E + 1,)``, ``tpl_pts`` its contour (pixels relative to the torso centre).
    """
    view = params.view(spec.elevation_index)
    renderer = SilhouetteRenderer(n_eta=params.mesh[0], n_omega=params.mesh[1])
    ids = np.arange(spec.start, spec.stop, dtype=np.int64)
    packed, ptrs, ptss = [], [], []
    for s in range(0, len(ids), 2048):
        masks = renderer.silhouettes(view, grid.poses(ids[s : s + 2048]))
        packed.append(np.packbits(masks.reshape(len(masks), -1), axis=1))
        p, q = contour_points(masks, view.cx, view.cy)
        ptrs.append(p)
        ptss.append(q)
    # identical silhouettes (e.g. an arm hidden behind the torso) are one item before clustering
    first, item_of_pose = unique_rows(np.concatenate(packed))
    counts = np.concatenate([np.diff(p) for p in ptrs])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    all_pts = np.concatenate(ptss) if ptss else np.zeros((0, 2), np.int16)
    u_counts = counts[first]
    u_ptr = np.concatenate([[0], np.cumsum(u_counts)]).astype(np.int64)
    u_pts = np.concatenate([all_pts[offsets[i] : offsets[i + 1]] for i in first]) if len(first) else all_pts[:0]
    leader, _, _ = _cluster(u_ptr, u_pts, params, spec.elevation_index, params.seed + spec.index)
    leaders = np.flatnonzero(leader == np.arange(len(leader)))
    ex_of_item = np.searchsorted(leaders, leader)
    ex_of_pose = ex_of_item[item_of_pose]
    member_ptr, members = _csr(ex_of_pose, ids, len(leaders))
    tpl_counts = u_counts[leaders]
    tpl_pts = np.concatenate([u_pts[u_ptr[i] : u_ptr[i + 1]] for i in leaders]) if len(leaders) else u_pts[:0]
    return {
        "ex_pose": ids[first[leaders]],
        "member_ptr": member_ptr,
        "members": members,
        "tpl_ptr": np.concatenate([[0], np.cumsum(tpl_counts)]).astype(np.int64),
        "tpl_pts": np.ascontiguousarray(tpl_pts, dtype=np.int16),
    }


def shard_to_bytes(shard: dict[str, NDArray[Any]]) -> bytes:
    """A shard as ``.npz`` bytes."""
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


def merge_work(params: LibraryParams, shard: dict[str, NDArray[Any]], elevation_index: int = 0) -> float:
    """Seconds the merge's per-exemplar work (clustering and tree) takes on one shard's exemplars.

    For extrapolating the merge of a build too large to run.
    """
    t0 = time.perf_counter()
    ptr, pts = shard["tpl_ptr"], shard["tpl_pts"]
    leader, dts, Y = _cluster(ptr, pts, params, elevation_index, params.seed)
    leaders = np.flatnonzero(leader == np.arange(len(leader)))
    view = params.view(elevation_index)
    sub_ptr = np.concatenate([[0], np.cumsum(np.diff(ptr)[leaders])]).astype(np.int64)
    sub_pts = np.concatenate([pts[ptr[i] : ptr[i + 1]] for i in leaders]).astype(np.int16)
    b = params.branching or auto_branching(len(leaders))
    build_tree(Y[leaders], dts[leaders], sub_ptr, sub_pts, view.cx, view.cy, b, params.seed)
    return time.perf_counter() - t0


def _subsample(ptr: IntArray, pts: NDArray[np.int16], cap: int) -> tuple[IntArray, NDArray[np.int16]]:
    if cap <= 0:
        return ptr, pts
    out, counts = [], []
    for i in range(len(ptr) - 1):
        p = pts[ptr[i] : ptr[i + 1]]
        if len(p) > cap:
            p = p[np.linspace(0, len(p) - 1, cap).round().astype(np.int64)]
        out.append(p)
        counts.append(len(p))
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), np.concatenate(out).astype(np.int16)


def merge_elevation(
    params: LibraryParams, grid: PoseGrid, elevation_index: int, shards: list[dict[str, NDArray[Any]]]
) -> tuple[dict[str, NDArray[Any]], NDArray[np.uint8], NDArray[np.float32], dict[str, Any]]:
    """Merge one elevation set's shards: cross-shard clustering, template tree (no thresholds yet).

    Returns the elevation set's arrays, the quantised distance images and descriptors of its
    exemplars, and statistics.
    """
    view = params.view(elevation_index)
    ex_pose = np.concatenate([s["ex_pose"] for s in shards])
    tpl_counts = np.concatenate([np.diff(s["tpl_ptr"]) for s in shards])
    tpl_ptr = np.concatenate([[0], np.cumsum(tpl_counts)]).astype(np.int64)
    tpl_pts = np.concatenate([s["tpl_pts"] for s in shards]).astype(np.int16)
    mem_counts = np.concatenate([np.diff(s["member_ptr"]) for s in shards])
    members = np.concatenate([s["members"] for s in shards])
    leader, dts, Y = _cluster(tpl_ptr, tpl_pts, params, elevation_index, params.seed + 7919 * (elevation_index + 1))
    leaders = np.flatnonzero(leader == np.arange(len(leader)))
    ex_of_item = np.searchsorted(leaders, leader)
    ex_of_pose = np.repeat(ex_of_item, mem_counts)
    member_ptr, members_sorted = _csr(ex_of_pose, members, len(leaders))
    P = grid.n_poses
    if len(members_sorted) != P or not np.array_equal(np.sort(members_sorted), np.arange(P)):
        raise RuntimeError(f"elevation set {elevation_index}: shards do not cover the {P} poses exactly once")
    pose_exemplar = np.empty(P, dtype=np.int32)
    pose_exemplar[members_sorted] = np.repeat(np.arange(len(leaders), dtype=np.int32), np.diff(member_ptr))
    full_counts = tpl_counts[leaders]
    full_ptr = np.concatenate([[0], np.cumsum(full_counts)]).astype(np.int64)
    full_pts = np.concatenate([tpl_pts[tpl_ptr[i] : tpl_ptr[i + 1]] for i in leaders]).astype(np.int16)
    ex_dts, ex_Y = dts[leaders], Y[leaders]
    b = params.branching or auto_branching(len(leaders))
    tree = build_tree(ex_Y, ex_dts, full_ptr, full_pts, view.cx, view.cy, b, params.seed + elevation_index)
    t_ptr, t_pts = _subsample(full_ptr, full_pts, params.max_template_points)
    ex_ref = np.zeros((len(leaders), 2), dtype=np.int16)
    for k in range(len(leaders)):
        p = full_pts[full_ptr[k] : full_ptr[k + 1]]
        if len(p):
            ex_ref[k] = -p.min(axis=0)
    arrays: dict[str, NDArray[Any]] = {
        "tpl_ptr": t_ptr,
        "tpl_pts": t_pts,
        "ex_ref": ex_ref,
        "ex_pose": ex_pose[leaders].astype(np.int64),
        "member_ptr": member_ptr,
        "members": members_sorted,
        "pose_exemplar": pose_exemplar,
        "level_ptr": tree.level_ptr,
        "node_tpl": tree.node_tpl,
        "child_ptr": tree.child_ptr,
        "children": tree.children,
    }
    lp = tree.level_ptr
    stats: dict[str, Any] = {
        "elevation_deg": params.elevations_deg[elevation_index],
        "n_poses": P,
        "n_shard_exemplars": len(ex_pose),
        "n_exemplars": len(leaders),
        "branching": b,
        "nodes_per_level": [int(lp[i + 1] - lp[i]) for i in range(len(lp) - 1)],
        "mean_template_points": float(np.diff(t_ptr).mean()) if len(leaders) else 0.0,
        "mean_node_radius_px": [float(tree.radii[lp[i] : lp[i + 1]].mean()) for i in range(len(lp) - 2)],
    }
    return arrays, ex_dts, ex_Y, stats


def _elevation_spacing(params: LibraryParams) -> float:
    e = np.radians(params.elevations_deg)
    return float(np.min(np.diff(e))) if len(e) > 1 else math.radians(15.0)


def merge_shards(
    params: LibraryParams,
    grid: PoseGrid,
    shards: list[dict[str, NDArray[Any]]],
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """Merge every shard of a build (in :func:`plan_shards` order) into a library.

    Returns
    -------
    header, arrays
        Ready for :func:`services.hypotheses.library.save_library`.
    """
    from services.hypotheses import training

    specs = plan_shards(params, grid.n_poses)
    if len(shards) != len(specs):
        raise ValueError(f"a build of these parameters has {len(specs)} shards, got {len(shards)}")
    set_arrays, set_stats = [], []
    for e in range(len(params.elevations_deg)):
        if progress:
            progress(f"merging elevation {params.elevations_deg[e]:g} deg")
        mine = [s for s, spec in zip(shards, specs, strict=True) if spec.elevation_index == e]
        arrays, _, _, stats = merge_elevation(params, grid, e, mine)
        set_arrays.append(arrays)
        set_stats.append(stats)
    provisional = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "params": params.to_dict(),
        "content_hash": "provisional",
        "elevation_sets": [dict(s, thresholds_px=[math.inf] * 4) for s in set_stats],
        "arrays": {},
    }
    lib = assemble(provisional, library_arrays(grid.configs, set_arrays, params))
    if progress:
        progress("training thresholds")
    index = training.pose_index(grid)
    spacing = _elevation_spacing(params)
    for e, eset in enumerate(lib.sets):
        train = training.make_samples(lib, eset, index, params.n_train, params.seed, spacing)
        parents = _parents(eset)
        dist = training.level_distances(lib, eset, parents, train)
        thr = training.thresholds_from(dist, params.threshold_quantile, params.threshold_margin)
        set_stats[e]["thresholds_px"] = [float(t) for t in thr]
        set_stats[e]["training"] = {
            "n": len(train),
            "reachable": int(np.sum(~np.isnan(dist[:, 0]))),
            "quantile": params.threshold_quantile,
            "median_distance_px": [float(np.nanmedian(dist[:, k])) for k in range(dist.shape[1])],
            "leaf_quantile_px": float(np.nanquantile(dist[:, -1], params.threshold_quantile)),
        }
        if params.n_validate:
            # the held-out traversal uses the thresholds just trained
            trained = dataclasses.replace(eset, thresholds=thr)
            lib_e = dataclasses.replace(lib, sets=tuple(trained if k == e else s for k, s in enumerate(lib.sets)))
            val = training.make_samples(lib_e, trained, index, params.n_validate, params.seed + 1_000_003, spacing)
            set_stats[e]["validation"] = training.validate(lib_e, trained, val, n_best=300, index=index)
    arrays = library_arrays(grid.configs, set_arrays, params)
    counts = {
        "poses": grid.n_poses,
        "body_configurations": grid.n_configs,
        "headings": grid.n_phi,
        "exemplars": int(sum(s["n_exemplars"] for s in set_stats)),
    }
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "params": params.to_dict(),
        "content_hash": content_hash(params.to_dict(), arrays),
        "counts": counts,
        "elevation_sets": set_stats,
        "arrays": {k: {"dtype": np.ascontiguousarray(a).dtype.str, "shape": list(a.shape)} for k, a in arrays.items()},
    }
    return header, arrays


def _parents(eset: Any) -> IntArray:
    out = np.full(eset.node_tpl.shape[0], -1, dtype=np.int64)
    for n in range(eset.node_tpl.shape[0]):
        out[eset.children[eset.child_ptr[n] : eset.child_ptr[n + 1]]] = n
    return out


# -- local builds -----------------------------------------------------------------------------------------
_WORKER_GRID: PoseGrid | None = None


def _init_worker(states: tuple[NDArray[np.float64], ...], configs: NDArray[np.uint8]) -> None:
    global _WORKER_GRID
    import cv2

    cv2.setNumThreads(1)
    _WORKER_GRID = PoseGrid(states=states, configs=configs)


def _run_shard(params_dict: dict[str, Any], spec: ShardSpec, path: str) -> int:
    if _WORKER_GRID is None:
        raise RuntimeError("worker not initialised")
    shard = build_shard(LibraryParams.from_dict(params_dict), _WORKER_GRID, spec)
    atomic_write_bytes(path, shard_to_bytes(shard))
    return spec.index


@contextlib.contextmanager
def _single_threaded_children() -> Any:
    """Spawned workers start with one BLAS / OpenMP thread each (the pool is the parallelism)."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in names}
    os.environ.update({k: "1" for k in names})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def shard_dir(out: str | os.PathLike[str], params: LibraryParams) -> Path:
    """Where :func:`build_library` keeps the shards of a build of ``params`` into ``out``."""
    o = Path(out)
    return o.with_name(o.name + ".shards") / params_hash(params)


def _load_shard(path: Path) -> dict[str, NDArray[Any]] | None:
    try:
        return shard_from_bytes(path.read_bytes())
    except (OSError, ValueError, EOFError):
        return None


def build_library(
    params: LibraryParams,
    out: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool = True,
    keep_shards: bool = False,
    on_shard: Callable[[int], None] | None = None,
) -> Library:
    """Build a library into the folder ``out`` (atomically), resuming from shards already on disk.

    Parameters
    ----------
    params : LibraryParams
    out : path of the library folder
    workers : int, optional
        Processes for the shards (default: all cores); 1 builds in this process.
    progress : bool
        Show tqdm progress bars on stderr.
    keep_shards : bool
        Keep the shard folder after a successful build.
    on_shard : callable, optional
        Called with each shard's index once it is on disk (in this process).
    """
    from tqdm import tqdm

    from services.hypotheses.library import load_library

    t0 = time.perf_counter()
    grid = make_grid(params)
    t_grid = time.perf_counter() - t0
    specs = plan_shards(params, grid.n_poses)
    folder = shard_dir(out, params)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"shard-{s.index:05d}.npz" for s in specs]
    todo = [s for s, p in zip(specs, paths, strict=True) if _load_shard(p) is None]
    n_workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
    bar = tqdm(
        total=len(specs), initial=len(specs) - len(todo), desc="library shards", unit="shard", disable=not progress
    )
    t1 = time.perf_counter()
    try:
        if n_workers == 1 or len(todo) <= 1:
            _init_worker(grid.states, grid.configs)
            for s in todo:
                _run_shard(params.to_dict(), s, str(paths[s.index]))
                bar.update(1)
                if on_shard:
                    on_shard(s.index)
        else:
            ctx = multiprocessing.get_context("spawn")
            with (
                _single_threaded_children(),
                ProcessPoolExecutor(
                    max_workers=n_workers,
                    mp_context=ctx,
                    initializer=_init_worker,
                    initargs=(grid.states, grid.configs),
                ) as pool,
            ):
                pending: set[Future[int]] = {
                    pool.submit(_run_shard, params.to_dict(), s, str(paths[s.index])) for s in todo
                }
                try:
                    while pending:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for f in done:
                            idx = f.result()
                            bar.update(1)
                            if on_shard:
                                on_shard(idx)
                except BaseException:
                    for f in pending:
                        f.cancel()
                    raise
    finally:
        bar.close()
    t_shards = time.perf_counter() - t1
    shards: list[dict[str, NDArray[Any]]] = []
    for p in paths:
        loaded = _load_shard(p)
        if loaded is None:
            raise RuntimeError(f"shard {p} is missing or unreadable after the build")
        shards.append(loaded)
    t2 = time.perf_counter()
    header, arrays = merge_shards(params, grid, shards, progress=(lambda m: tqdm.write(m)) if progress else None)
    t_merge = time.perf_counter() - t2
    header["build"] = {
        "seconds_total": round(time.perf_counter() - t0, 2),
        "seconds_enumerate": round(t_grid, 2),
        "seconds_shards": round(t_shards, 2),
        "shards_built": len(todo),
        "shards_total": len(specs),
        "seconds_merge": round(t_merge, 2),
        "workers": n_workers,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    save_library(out, header, arrays)
    if not keep_shards:
        shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            folder.parent.rmdir()
    return load_library(out)


def build_in_memory(params: LibraryParams, specs: Iterable[ShardSpec] | None = None) -> Library:
    """Build a library in this process without touching the disk (tests, small custom libraries)."""
    grid = make_grid(params)
    all_specs = plan_shards(params, grid.n_poses)
    chosen = list(specs) if specs is not None else all_specs
    shards = [build_shard(params, grid, s) for s in chosen]
    header, arrays = merge_shards(params, grid, shards)
    return assemble(header, arrays)
