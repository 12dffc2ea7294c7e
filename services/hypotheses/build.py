"""Building an exemplar library: independent shards, a tree of merges, one final merge.

1. :func:`plan_shards` cuts the pose ids of each elevation set into ranges of
   ``params.shard_poses``. The cut depends only on the parameters, never on the number of workers,
   so any way of running the shards gives the same library.
2. :func:`build_shard` renders its poses' silhouettes, merges identical ones, and clusters the rest
   by chamfer similarity (leader clustering, :mod:`services.hypotheses.cluster`). It returns
   plain arrays (:func:`shard_to_bytes` / :func:`shard_from_bytes` for storage or a task queue).
3. :func:`plan_build` adds the tree merge: while an elevation set has more than
   ``params.merge_fanout`` shards (or merged groups), they are cut, in order, into that many
   groups at most and each group is clustered once more by :func:`merge_group`, which returns a
   merged group in the shard format (so that it can be merged again). Each group is a unit of
   work; the final merge sees at most ``merge_fanout`` inputs per set. Like the shard cut, the
   tree depends only on the parameters.
4. :func:`merge_final` takes each elevation set's top-level inputs, clusters their exemplars once
   more, builds the template tree and trains the thresholds (:mod:`services.hypotheses.training`).
   :func:`merge_shards` runs steps 3 and 4 in this process.

:func:`build_library` runs it all locally: shards, then the merge groups level by level, in a
process pool, each written atomically to ``<out>.shards/<params hash>/`` and skipped when already
there (so an interrupted build resumes), progress bars, then the final merge and an atomic write of
the library folder. :func:`write_shard`, :func:`write_merge` and :func:`write_library` are the
same steps for a task queue (``services.jobs.library`` runs them as Celery tasks).

An exemplar's members were within ``exemplar_tau_px`` of their shard leader, which is within
``exemplar_tau_px`` of the final leader; the chamfer distance is no metric, so this bounds the
member-to-exemplar distance only loosely (in practice below 2.5 times ``exemplar_tau_px``). Every
exemplar carries the largest sum of hops from a member to it (``ex_radius``), and no merge, at any
level of the tree, lets that sum exceed ``2 * exemplar_tau_px``, the flat merge's own bound
(:func:`services.hypotheses.chamfer.leader_clusters_bounded`). With one merge level (a set of at
most ``merge_fanout`` shards) that bound never bites and the result is the flat merge's. With more,
the library differs from the flat merge of the same shards (other leaders; somewhat more
exemplars, as later levels may merge less), but is as valid: every pose belongs to exactly one
exemplar, within the same bound of hops.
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
import zipfile
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses.chamfer import leader_clusters_bounded, quantised_dts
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
from services.io.files import FormatError, atomic_write_bytes, read_json, write_json
from services.threads import THREAD_VARIABLES

IntArray = NDArray[np.int64]

SHARD_KEYS = ("ex_pose", "member_ptr", "members", "tpl_ptr", "tpl_pts", "ex_radius")

CHAIN_TAUS = 2.0
"""No member is more than this many ``exemplar_tau_px`` of hops from its exemplar (shard, then merges)."""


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
    ptr: IntArray,
    pts: NDArray[np.int16],
    params: LibraryParams,
    elevation_index: int,
    seed: int,
    radius: NDArray[np.float64] | None = None,
) -> tuple[IntArray, NDArray[np.float64], NDArray[np.uint8], NDArray[np.float32]]:
    """Leader clustering of templates (each standing for members ``radius`` px of hops away, default 0).

    Returns each one's leader, the leaders' new radii, the distance images and the descriptors.
    """
    view = params.view(elevation_index)
    n = len(ptr) - 1
    ids = np.arange(n, dtype=np.int64)
    dts = quantised_dts(ptr, pts, ids, view.cx, view.cy, view.width, view.height, params.cluster_dt_cap_px)
    desc = block_descriptors(dts, params.descriptor_block)
    mean, axes = pca(desc, params.pca_dims, seed)
    Y = project(desc, mean, axes)
    knn = nearest_neighbours(Y, params.knn)
    r0 = np.zeros(n) if radius is None else np.ascontiguousarray(radius, dtype=np.float64)
    tau = params.exemplar_tau_px
    leader, r = leader_clusters_bounded(ids, knn, dts, ptr, pts, view.cx, view.cy, tau, r0, CHAIN_TAUS * tau)
    return leader, r, dts, Y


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
        groups; ``tpl_ptr (E + 1,)``, ``tpl_pts`` its contour (pixels relative to the torso centre);
        ``ex_radius (E,)`` the largest chamfer distance (pixels) from a member's silhouette to it.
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
    leader, radius, _, _ = _cluster(u_ptr, u_pts, params, spec.elevation_index, params.seed + spec.index)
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
        "ex_radius": radius[leaders].astype(np.float64),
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
    leader, _, dts, Y = _cluster(ptr, pts, params, elevation_index, params.seed, shard["ex_radius"])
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


def shard_name(index: int) -> str:
    """File stem of shard ``index`` in the shard folder."""
    return f"shard-{index:05d}"


@dataclass(frozen=True)
class MergeSpec:
    """One group of the tree merge: the nodes ``inputs`` (shards or groups of the level below, file
    stems, all of elevation set ``elevation_index``) clustered into one node of ``level`` (1 upwards)."""

    index: int
    elevation_index: int
    level: int
    group: int
    inputs: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"merge-e{self.elevation_index:02d}-l{self.level}-{self.group:05d}"


@dataclass(frozen=True)
class BuildPlan:
    """Every unit of work of a build: shards, merge groups (level by level), the final merge's inputs.

    Attributes
    ----------
    shards : the shards, :func:`plan_shards`
    merges : the merge groups in level order (a group's inputs all come from earlier units)
    finals : per elevation set, the node names its final merge takes (at most ``merge_fanout``)
    """

    shards: tuple[ShardSpec, ...]
    merges: tuple[MergeSpec, ...]
    finals: tuple[tuple[str, ...], ...]

    @property
    def levels(self) -> list[list[MergeSpec]]:
        """The merge groups by level (the groups of one level are independent of each other)."""
        out: dict[int, list[MergeSpec]] = {}
        for m in self.merges:
            out.setdefault(m.level, []).append(m)
        return [out[k] for k in sorted(out)]


def plan_build(params: LibraryParams, n_poses: int) -> BuildPlan:
    """The shards and the tree merge of a build (a function of the parameters and the pose count only)."""
    if n_poses < 1:
        raise ValueError(f"a library needs at least one pose, got n_poses={n_poses}")
    shards = plan_shards(params, n_poses)
    fanout = params.merge_fanout
    per_set: list[list[tuple[int, int, tuple[str, ...]]]] = []
    finals: list[tuple[str, ...]] = []
    for e in range(len(params.elevations_deg)):
        nodes = [shard_name(s.index) for s in shards if s.elevation_index == e]
        mine: list[tuple[int, int, tuple[str, ...]]] = []
        level = 1
        while len(nodes) > fanout:
            cuts = np.array_split(np.arange(len(nodes)), math.ceil(len(nodes) / fanout))
            groups = [tuple(nodes[i] for i in c) for c in cuts]
            mine += [(level, g, inputs) for g, inputs in enumerate(groups)]
            nodes = [MergeSpec(0, e, level, g, ()).name for g in range(len(groups))]
            level += 1
        per_set.append(mine)
        finals.append(tuple(nodes))
    flat = sorted((level, e, g, inputs) for e, mine in enumerate(per_set) for level, g, inputs in mine)
    merges = tuple(MergeSpec(k, e, level, g, inputs) for k, (level, e, g, inputs) in enumerate(flat))
    return BuildPlan(shards=tuple(shards), merges=merges, finals=tuple(finals))


def _concat(inputs: list[dict[str, NDArray[Any]]]) -> dict[str, NDArray[Any]]:
    """The exemplars of several shards (or merged groups) in one list, in input order."""
    if not inputs:
        raise ValueError("a merge needs at least one input")
    tpl_counts = np.concatenate([np.diff(s["tpl_ptr"]) for s in inputs])
    return {
        "ex_pose": np.concatenate([s["ex_pose"] for s in inputs]).astype(np.int64),
        "tpl_counts": tpl_counts,
        "tpl_ptr": np.concatenate([[0], np.cumsum(tpl_counts)]).astype(np.int64),
        "tpl_pts": np.concatenate([s["tpl_pts"] for s in inputs]).astype(np.int16),
        "mem_counts": np.concatenate([np.diff(s["member_ptr"]) for s in inputs]),
        "members": np.concatenate([s["members"] for s in inputs]).astype(np.int64),
        "ex_radius": np.concatenate([s["ex_radius"] for s in inputs]).astype(np.float64),
    }


def _regroup(
    cat: dict[str, NDArray[Any]], leader: IntArray
) -> tuple[IntArray, IntArray, IntArray, IntArray, NDArray[np.int16]]:
    """Leaders, the members of each (CSR, sorted) and the leaders' templates (CSR)."""
    leaders = np.flatnonzero(leader == np.arange(len(leader)))
    ex_of_item = np.searchsorted(leaders, leader)
    ex_of_pose = np.repeat(ex_of_item, cat["mem_counts"])
    member_ptr, members = _csr(ex_of_pose, cat["members"], len(leaders))
    ptr, pts = cat["tpl_ptr"], cat["tpl_pts"]
    counts = cat["tpl_counts"][leaders]
    t_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    t_pts = np.concatenate([pts[ptr[i] : ptr[i + 1]] for i in leaders]).astype(np.int16) if len(leaders) else pts[:0]
    return leaders, member_ptr, members, t_ptr, t_pts


def _merge_seed(params: LibraryParams, elevation_index: int, level: int, group: int) -> int:
    # level 0 is the final merge, whose seed predates the tree merge (flat merges keep their results)
    return params.seed + 7919 * (elevation_index + 1) + 1_000_003 * level + 104_729 * group


def merge_group(
    params: LibraryParams, spec: MergeSpec, inputs: list[dict[str, NDArray[Any]]]
) -> dict[str, NDArray[Any]]:
    """Cluster one group of the tree merge: its inputs' exemplars, into one node in the shard format.

    Parameters
    ----------
    inputs : the nodes named by ``spec.inputs``, in that order (shards or merged groups)

    Returns
    -------
    dict of arrays
        As :func:`build_shard`: the group's exemplars, each linking to every pose of its inputs'
        exemplars it absorbed.
    """
    if len(inputs) != len(spec.inputs):
        raise ValueError(f"merge group {spec.name} takes {len(spec.inputs)} inputs, got {len(inputs)}")
    cat = _concat(inputs)
    seed = _merge_seed(params, spec.elevation_index, spec.level, spec.group)
    leader, radius, _, _ = _cluster(
        cat["tpl_ptr"], cat["tpl_pts"], params, spec.elevation_index, seed, cat["ex_radius"]
    )
    leaders, member_ptr, members, t_ptr, t_pts = _regroup(cat, leader)
    return {
        "ex_pose": cat["ex_pose"][leaders],
        "member_ptr": member_ptr,
        "members": members,
        "tpl_ptr": t_ptr,
        "tpl_pts": np.ascontiguousarray(t_pts, dtype=np.int16),
        "ex_radius": radius[leaders].astype(np.float64),
    }


def merge_elevation(
    params: LibraryParams, grid: PoseGrid, elevation_index: int, shards: list[dict[str, NDArray[Any]]]
) -> tuple[dict[str, NDArray[Any]], NDArray[np.uint8], NDArray[np.float32], dict[str, Any]]:
    """The final merge of one elevation set: clustering of its top-level inputs (shards or merged groups),
    template tree (no thresholds yet).

    Returns the elevation set's arrays, the quantised distance images and descriptors of its
    exemplars, and statistics.
    """
    view = params.view(elevation_index)
    cat = _concat(shards)
    seed = _merge_seed(params, elevation_index, 0, 0)
    leader, radius, dts, Y = _cluster(cat["tpl_ptr"], cat["tpl_pts"], params, elevation_index, seed, cat["ex_radius"])
    leaders, member_ptr, members_sorted, full_ptr, full_pts = _regroup(cat, leader)
    P = grid.n_poses
    if len(members_sorted) != P or not np.array_equal(np.sort(members_sorted), np.arange(P)):
        raise RuntimeError(f"elevation set {elevation_index}: shards do not cover the {P} poses exactly once")
    pose_exemplar = np.empty(P, dtype=np.int32)
    pose_exemplar[members_sorted] = np.repeat(np.arange(len(leaders), dtype=np.int32), np.diff(member_ptr))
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
        "ex_pose": cat["ex_pose"][leaders].astype(np.int64),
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
        "n_final_merge_inputs": len(shards),
        "n_final_merge_exemplars": len(cat["ex_pose"]),
        "n_exemplars": len(leaders),
        "max_hops_px": float(radius[leaders].max()) if len(leaders) else 0.0,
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
    """Merge every shard of a build (in :func:`plan_shards` order) into a library, in this process:
    the tree merge of :func:`plan_build`, then :func:`merge_final`.

    Returns
    -------
    header, arrays
        Ready for :func:`services.hypotheses.library.save_library`.
    """
    plan = plan_build(params, grid.n_poses)
    if len(shards) != len(plan.shards):
        raise ValueError(f"a build of these parameters has {len(plan.shards)} shards, got {len(shards)}")
    nodes = {shard_name(spec.index): s for spec, s in zip(plan.shards, shards, strict=True)}
    for m in plan.merges:
        if progress:
            progress(f"merging group {m.name} ({len(m.inputs)} inputs)")
        nodes[m.name] = merge_group(params, m, [nodes[n] for n in m.inputs])
        for n in m.inputs:
            del nodes[n]
    return merge_final(params, grid, [[nodes[n] for n in f] for f in plan.finals], progress)


def merge_final(
    params: LibraryParams,
    grid: PoseGrid,
    tops: list[list[dict[str, NDArray[Any]]]],
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """The final merge: per elevation set, its top-level nodes (``BuildPlan.finals``, loaded) into
    exemplars, template tree and thresholds.

    Returns
    -------
    header, arrays
        Ready for :func:`services.hypotheses.library.save_library`.
    """
    from services.hypotheses import training

    if len(tops) != len(params.elevations_deg):
        raise ValueError(f"the final merge takes one list of nodes per elevation set, got {len(tops)} lists")
    set_arrays, set_stats = [], []
    for e in range(len(params.elevations_deg)):
        if progress:
            progress(f"merging elevation {params.elevations_deg[e]:g} deg")
        arrays, _, _, stats = merge_elevation(params, grid, e, tops[e])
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


# -- the steps on storage: shared by the local pool and the task queue ---------------------------------
BUILD_DOC = "build.json"
"""In the shard folder: the parameters and pose count of its build (every step checks them)."""

_NODE_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError, EOFError, zipfile.BadZipFile)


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
    """Create the shard folder with its ``build.json`` (or check the one there) and return the plan."""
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


def folder_plan(params: LibraryParams, folder: str | os.PathLike[str]) -> BuildPlan:
    """The plan of the build whose shard folder this is (:func:`prepare_folder` wrote it)."""
    path = Path(folder) / BUILD_DOC
    try:
        doc = read_json(path)
    except FormatError as exc:
        raise ValueError(f"{folder} is no prepared shard folder: {exc}") from None
    if doc.get("params") != params.to_dict():
        raise ValueError(f"{folder} holds the shards of another build than these parameters")
    return plan_build(params, int(doc["n_poses"]))


def write_shard(
    params: LibraryParams, folder: str | os.PathLike[str], index: int, grid: PoseGrid | None = None
) -> bool:
    """Build shard ``index`` into the shard folder unless it is there already.

    Idempotent (a repeated call changes nothing), so a task queue may deliver it twice.

    Returns
    -------
    bool
        True when this call built it.
    """
    path = node_path(folder, shard_name(index))
    if node_ok(path):
        return False
    g = grid if grid is not None else make_grid(params)
    specs = plan_shards(params, g.n_poses)
    if not 0 <= index < len(specs):
        raise ValueError(f"shard index must be in 0..{len(specs) - 1} for these parameters, got {index}")
    atomic_write_bytes(path, shard_to_bytes(build_shard(params, g, specs[index])))
    return True


def write_merge(params: LibraryParams, folder: str | os.PathLike[str], index: int) -> bool:
    """Merge group ``index`` of the plan (its inputs must be in the folder) unless it is there already.

    Idempotent, like :func:`write_shard`. Returns True when this call merged it.
    """
    plan = folder_plan(params, folder)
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
    params: LibraryParams,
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

    Returns
    -------
    dict
        The library's header.
    """
    g = grid if grid is not None else make_grid(params)
    plan = plan_build(params, g.n_poses)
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


# -- local builds -----------------------------------------------------------------------------------------
_WORKER_GRID: PoseGrid | None = None


def _init_worker(states: tuple[NDArray[np.float64], ...], configs: NDArray[np.uint8]) -> None:
    global _WORKER_GRID
    import cv2

    cv2.setNumThreads(1)
    _WORKER_GRID = PoseGrid(states=states, configs=configs)


def _run_shard(params_dict: dict[str, Any], folder: str, index: int) -> int:
    if _WORKER_GRID is None:
        raise RuntimeError("worker not initialised")
    write_shard(LibraryParams.from_dict(params_dict), folder, index, grid=_WORKER_GRID)
    return index


def _run_merge(params_dict: dict[str, Any], folder: str, index: int) -> int:
    write_merge(LibraryParams.from_dict(params_dict), folder, index)
    return index


@contextlib.contextmanager
def _single_threaded_children() -> Any:
    """Spawned workers start with one BLAS / OpenMP thread each (the pool is the parallelism)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: "1" for k in THREAD_VARIABLES})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_units(
    pool: ProcessPoolExecutor | None,
    fn: Callable[[dict[str, Any], str, int], int],
    params: LibraryParams,
    folder: Path,
    indices: list[int],
    bar: Any,
    on_done: Callable[[int], None] | None = None,
) -> None:
    """Run independent units (one level of the build) in the pool, or here without one."""
    if pool is None:
        for i in indices:
            fn(params.to_dict(), str(folder), i)
            bar.update(1)
            if on_done:
                on_done(i)
        return
    pending: set[Future[int]] = {pool.submit(fn, params.to_dict(), str(folder), i) for i in indices}
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                idx = f.result()
                bar.update(1)
                if on_done:
                    on_done(idx)
    except BaseException:
        for f in pending:
            f.cancel()
        raise


def build_library(
    params: LibraryParams,
    out: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool = True,
    keep_shards: bool = False,
    on_shard: Callable[[int], None] | None = None,
) -> Library:
    """Build a library into the folder ``out`` (atomically), resuming from shards and merged groups on disk.

    Parameters
    ----------
    params : LibraryParams
    out : path of the library folder
    workers : int, optional
        Processes for the shards and merge groups (default: all cores); 1 builds in this process.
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
    folder = shard_dir(out, params)
    plan = prepare_folder(params, folder, grid.n_poses)
    todo = [s.index for s in plan.shards if not node_ok(node_path(folder, shard_name(s.index)))]
    merges_todo = sum(not node_ok(node_path(folder, m.name)) for m in plan.merges)
    n_workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
    shard_bar = tqdm(
        total=len(plan.shards),
        initial=len(plan.shards) - len(todo),
        desc="library shards",
        unit="shard",
        disable=not progress,
    )
    t1 = time.perf_counter()
    t_shards = 0.0
    with contextlib.ExitStack() as stack:
        pool: ProcessPoolExecutor | None = None
        if n_workers == 1 or len(todo) + merges_todo <= 1:
            _init_worker(grid.states, grid.configs)
        else:
            stack.enter_context(_single_threaded_children())
            pool = stack.enter_context(
                ProcessPoolExecutor(
                    max_workers=n_workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(grid.states, grid.configs),
                )
            )
        with shard_bar:
            _run_units(pool, _run_shard, params, folder, todo, shard_bar, on_shard)
        t_shards = time.perf_counter() - t1
        if plan.merges:
            merge_bar = tqdm(
                total=len(plan.merges),
                initial=len(plan.merges) - merges_todo,
                desc="library merge groups",
                unit="group",
                disable=not progress,
            )
            with merge_bar:
                for level in plan.levels:
                    mine = [m.index for m in level if not node_ok(node_path(folder, m.name))]
                    _run_units(pool, _run_merge, params, folder, mine, merge_bar)
    t_groups = time.perf_counter() - t1 - t_shards
    build = {
        "seconds_enumerate": round(t_grid, 2),
        "seconds_shards": round(t_shards, 2),
        "shards_built": len(todo),
        "shards_total": len(plan.shards),
        "seconds_merge_groups": round(t_groups, 2),
        "merge_groups_built": merges_todo,
        "merge_groups_total": len(plan.merges),
        "workers": n_workers,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    build["seconds_before_merge"] = time.perf_counter() - t0
    write_library(
        params,
        folder,
        out,
        build=build,
        keep_shards=keep_shards,
        grid=grid,
        progress=(lambda m: tqdm.write(m)) if progress else None,
    )
    return load_library(out)


def build_in_memory(params: LibraryParams, specs: Iterable[ShardSpec] | None = None) -> Library:
    """Build a library in this process without touching the disk (tests, small custom libraries)."""
    grid = make_grid(params)
    all_specs = plan_shards(params, grid.n_poses)
    chosen = list(specs) if specs is not None else all_specs
    shards = [build_shard(params, grid, s) for s in chosen]
    header, arrays = merge_shards(params, grid, shards)
    return assemble(header, arrays)
