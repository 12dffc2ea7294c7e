"""Building an exemplar library (the algorithm): independent shards, a tree of merges, one final merge.

1. :func:`plan_shards` cuts the pose ids of each elevation set into ranges of
   ``params.shard_poses``. The cut depends only on the parameters, never on the number of workers,
   so any way of running the shards gives the same library.
2. :func:`build_shard` renders its poses' silhouettes, merges identical ones, and clusters the rest
   by chamfer similarity (leader clustering, :mod:`services.hypotheses.cluster`). It returns
   plain arrays (:data:`SHARD_KEYS`).
3. :func:`plan_build` adds the tree merge: while an elevation set has more than
   ``params.merge_fanout`` shards (or merged groups), they are cut, in order, into that many
   groups at most and each group is clustered once more by :func:`merge_group`, which returns a
   merged group in the shard format (so that it can be merged again). Each group is a unit of
   work; the final merge sees at most ``merge_fanout`` inputs per set. Like the shard cut, the
   tree depends only on the parameters.
4. :func:`merge_final` takes each elevation set's top-level inputs, clusters their exemplars once
   more, builds the template tree and trains the thresholds (:mod:`services.hypotheses.training`).
   :func:`merge_shards` runs steps 3 and 4 in this process.

Everything here takes and returns arrays; nothing touches the disk. :func:`build_in_memory` runs it
all in this process. The same steps on a shard folder, one unit of work per call, are
:mod:`services.hypotheses.shards` (shared by the local process pool,
:func:`services.hypotheses.pool.build_library`, and the Celery tasks of :mod:`services.jobs.library`).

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

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses.chamfer import leader_clusters_bounded, quantised_dts
from services.hypotheses.cluster import block_descriptors, nearest_neighbours, pca, project
from services.hypotheses.grid import PoseGrid, body_configurations
from services.hypotheses.library import Library, LibraryParams, assemble, state_table
from services.hypotheses.raster import SilhouetteRenderer, contour_points
from services.hypotheses.tree import auto_branching, build_tree
from services.io.library import FORMAT, FORMAT_VERSION, make_header, pack_arrays

IntArray = NDArray[np.int64]

SHARD_KEYS = ("ex_pose", "member_ptr", "members", "tpl_ptr", "tpl_pts", "ex_radius")
"""The arrays of a shard or merged group (:func:`build_shard`, :func:`merge_group`)."""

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
        cfg = body_configurations(states, tolerance=params.collision_tolerance, keep=params.factor_masks())
        if cfg.states is None:
            raise RuntimeError("body configurations were not materialised")
        _GRIDS.clear()
        _GRIDS[key] = PoseGrid(states=tuple(states), configs=cfg.states)
    return _GRIDS[key]


def count_poses(params: LibraryParams) -> dict[str, int]:
    """Enumerate and prune the full grid without holding it: the counts of every step."""
    cfg = body_configurations(
        params.angle_states(), tolerance=params.collision_tolerance, materialise=False, keep=params.factor_masks()
    )
    n_phi = len(params.angle_states()[0])
    c = dict(cfg.counts)
    c["headings"] = n_phi
    c["grid"] = c["grid_without_phi"] * n_phi
    c["plausible"] = c["plausible_without_phi"] * n_phi
    c["valid"] = c["valid_without_phi"] * n_phi
    if "kept_without_phi" in c:
        c["kept"] = c["kept_without_phi"] * n_phi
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
        Ready for :func:`services.io.library.save_library`.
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
        Ready for :func:`services.io.library.save_library`.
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
    lib = assemble(provisional, pack_arrays(grid.configs, state_table(params), set_arrays))
    if progress:
        progress("training thresholds")
    index = training.pose_index(grid)
    spacing = _elevation_spacing(params)
    for e, eset in enumerate(lib.sets):
        train = training.make_samples(lib, eset, index, params.n_train, params.seed, spacing)
        parents = node_parents(eset)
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
    arrays = pack_arrays(grid.configs, state_table(params), set_arrays)
    counts = {
        "poses": grid.n_poses,
        "body_configurations": grid.n_configs,
        "headings": grid.n_phi,
        "exemplars": int(sum(s["n_exemplars"] for s in set_stats)),
    }
    return make_header(params.to_dict(), arrays, counts, set_stats), arrays


def node_parents(eset: Any) -> IntArray:
    """(n_nodes,) int64: the parent node of every tree node of an elevation set (-1 at the top level)."""
    out = np.full(eset.node_tpl.shape[0], -1, dtype=np.int64)
    for n in range(eset.node_tpl.shape[0]):
        out[eset.children[eset.child_ptr[n] : eset.child_ptr[n + 1]]] = n
    return out


def build_in_memory(params: LibraryParams, specs: Iterable[ShardSpec] | None = None) -> Library:
    """Build a library in this process without touching the disk (tests, small custom libraries)."""
    grid = make_grid(params)
    all_specs = plan_shards(params, grid.n_poses)
    chosen = list(specs) if specs is not None else all_specs
    shards = [build_shard(params, grid, s) for s in chosen]
    header, arrays = merge_shards(params, grid, shards)
    return assemble(header, arrays)
