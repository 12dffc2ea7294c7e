"""3D pose candidates from single-view matches (paper section 3.4, last part).

For each view of a person: match the template tree (:mod:`services.hypotheses.matching`), keep the
``N_i`` best exemplars, and expand the poses each groups. The exemplar's torso centre is
back-projected along its ray at depths around the root estimate; depths whose points fall on the
person's foreground in the other views survive (the epipolar search). Each surviving pose and
position is then scored in the other views: the pose's joint angles, turned to each other view's
relative heading, index the exemplar of the same joint angles there (the cross-view look-up,
:class:`CrossViewTable`), whose chamfer distance at the projected torso centre is taken. A
candidate's score is the mean chamfer distance over the views (pixels at the library's scale;
lower is better); each pose keeps its best depth.

Pose angles are world angles: ``torso_phi`` is the absolute heading, the exemplar's
view-relative heading plus the viewer's azimuth (:func:`services.hypotheses.matching.viewer_angles`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from services.body.model import N_DOF, wrap_angle
from services.geometry.camera import Camera, Rig
from services.hypotheses.chamfer import score_pairs, template_distance
from services.hypotheses.config import HypothesisConfig
from services.hypotheses.library import Library
from services.hypotheses.matching import Canvas, make_canvas, match_canvas, viewer_angles
from services.hypotheses.rigs import working_point
from services.preprocess.results import FramePreprocess, PersonView
from services.render.model import silhouette_edges

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Candidates:
    """Ranked candidate 3D poses of one person in one frame.

    Attributes
    ----------
    poses : (K, 13) float array, radians
        World angles (``torso_phi`` the absolute heading), best first.
    roots : (K, 3) float array, metres, world frame
        Torso centres.
    scores : (K,) float array, pixels
        Mean chamfer distance over the views that scored the candidate (lower is better).
    view_scores : (K, C) float array, pixels
        Per camera of the rig (rig order); NaN where a view did not score it.
    source_view : (K,) int array
        The camera (rig index) whose match proposed the candidate.
    exemplar : (K,) int array
        The proposing exemplar (in that view's elevation set).
    stats : dict
        ``views``: per camera, the elevation set, matches, tree evaluations and nodes visited, surviving and
        expanded positions, candidates, and milliseconds (``ms_*`` wall clock, ``cpu_ms_*`` CPU time) of the
        matching and of the whole view; ``skipped``: cameras not matched and why; ``ms_total``.
    """

    poses: FloatArray
    roots: FloatArray
    scores: FloatArray
    view_scores: FloatArray
    source_view: IntArray
    exemplar: IntArray
    stats: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @classmethod
    def empty(cls, n_views: int, stats: dict[str, Any] | None = None) -> Candidates:
        return cls(
            poses=np.zeros((0, N_DOF)),
            roots=np.zeros((0, 3)),
            scores=np.zeros(0),
            view_scores=np.zeros((0, n_views)),
            source_view=np.zeros(0, dtype=np.int64),
            exemplar=np.zeros(0, dtype=np.int64),
            stats=stats or {},
        )


class CrossViewTable:
    """The cross-view look-up of a rig: from a pose seen in one camera to its exemplar in another.

    A pose id of the library seen from camera ``i`` has a view-relative heading; seen from camera
    ``j`` the same joint angles have that heading plus ``a_i - a_j`` (the viewers' azimuths at the
    person), rounded to the library's heading states: a heading shift ``s_ij``. The table of a pair
    is the exemplar, in camera ``j``'s elevation set, of every pose id shifted by ``s_ij``. Azimuths
    and elevations depend on where the person is; tables are computed from the calibration at the
    rig's working point on construction (:func:`working_point`, or ``point``) and for any other
    position on demand, shared between positions that give the same shift and elevation set.

    Parameters
    ----------
    rig : Rig
    library : Library
    point : (3,) float array, optional
        Where to precompute the tables; default the rig's working point.
    """

    def __init__(self, rig: Rig, library: Library, point: FloatArray | None = None) -> None:
        self.rig = rig
        self.library = library
        self._gathers: dict[tuple[int, int], NDArray[np.int32]] = {}
        self.point = working_point(rig) if point is None else np.asarray(point, dtype=np.float64).reshape(3)
        for i in range(len(rig.cameras)):
            for j in range(len(rig.cameras)):
                if i != j:
                    self.targets(i, j, self.point)

    def view_state(self, camera: int, point: FloatArray) -> tuple[float, int]:
        """Viewer azimuth (radians) of a camera at a point and its elevation set index."""
        az, el = viewer_angles(self.rig.cameras[camera], point)
        return az, self.library.nearest_set(el)[0].index

    def shift(self, i: int, j: int, point: FloatArray) -> int:
        """Heading states to add to a pose seen from camera ``i`` to see it from camera ``j``."""
        ai, _ = self.view_state(i, point)
        aj, _ = self.view_state(j, point)
        step = self.library.grid.phi_step
        return round(float(wrap_angle(ai - aj)) / step) % self.library.grid.n_phi

    def shifts(self, i: int, j: int, points: FloatArray) -> IntArray:
        """:meth:`shift` for many points ``(n, 3)`` at once."""
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ci, cj = self.rig.cameras[i].center, self.rig.cameras[j].center
        ai = np.arctan2(ci[1] - P[:, 1], ci[0] - P[:, 0])
        aj = np.arctan2(cj[1] - P[:, 1], cj[0] - P[:, 0])
        out: IntArray = (
            np.rint(wrap_angle(ai - aj) / self.library.grid.phi_step).astype(np.int64) % self.library.grid.n_phi
        )
        return out

    def gather(self, elevation_set: int, shift: int) -> NDArray[np.int32]:
        """(P,) int32: the exemplar in elevation set ``elevation_set`` of every pose id turned by ``shift`` states."""
        key = (elevation_set, shift)
        if key not in self._gathers:
            grid = self.library.grid
            shifted = grid.shifted(np.arange(grid.n_poses, dtype=np.int64), shift)
            self._gathers[key] = np.asarray(self.library.sets[elevation_set].pose_exemplar)[shifted]
        return self._gathers[key]

    def targets(self, i: int, j: int, point: FloatArray | None = None) -> NDArray[np.int32]:
        """(P,) int32: for each pose id as seen from camera ``i``, its exemplar in camera ``j``'s set."""
        p = self.point if point is None else point
        _, ej = self.view_state(j, p)
        return self.gather(ej, self.shift(i, j, p))

    def exemplar_map(self, i: int, j: int, point: FloatArray | None = None) -> tuple[IntArray, IntArray]:
        """Exemplar-level table: CSR ``(ptr, targets)`` from each exemplar of camera ``i``'s set to the
        distinct exemplars of camera ``j``'s set that its poses map to."""
        p = self.point if point is None else point
        _, ei = self.view_state(i, p)
        src = self.library.sets[ei]
        tgt = self.targets(i, j, p)
        out, counts = [], []
        for k in range(src.n_exemplars):
            u = np.unique(tgt[src.members_of(k)]).astype(np.int64)
            out.append(u)
            counts.append(len(u))
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), np.concatenate(out)


_TABLES: dict[tuple[int, str], CrossViewTable] = {}


def cross_view_table(rig: Rig, library: Library) -> CrossViewTable:
    """The cross-view table of a rig and library, computed once per process."""
    key = (hash(tuple((c.name, c.R.tobytes(), c.t.tobytes()) for c in rig.cameras)), library.content_hash)
    if key not in _TABLES:
        if len(_TABLES) >= 8:
            _TABLES.clear()
        _TABLES[key] = CrossViewTable(rig, library)
    return _TABLES[key]


def leaf_quantile(library: Library, elevation_set: int) -> float:
    """The distance (pixels) the true exemplar stayed under in training, at the library's survival quantile."""
    info = library.sets[elevation_set].info.get("training", {})
    value = info.get("leaf_quantile_px")
    return float(value) if value is not None else float(library.params.tau_px) / 2


@dataclass(frozen=True, eq=False)
class _View:
    rig_index: int
    camera: Camera
    pview: PersonView
    canvas: Canvas


def _edge_pixels(v: PersonView, with_mask: bool) -> FloatArray:
    e = v.edges
    if with_mask and v.mask.size:
        e = e | silhouette_edges(v.mask)
    ys, xs = np.nonzero(e)
    return np.stack([xs + v.bbox[0], ys + v.bbox[1]], axis=1).astype(np.float64)


def _on_foreground(v: PersonView, camera: Camera, uv: FloatArray) -> NDArray[np.bool_]:
    """Whether points (pixels) fall on the person's improved mask; points outside the image pass (unknown there)."""
    u0, v0, w, h = v.bbox
    c = np.rint(uv[:, 0]).astype(np.int64) - u0
    r = np.rint(uv[:, 1]).astype(np.int64) - v0
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    out = ~camera.in_image(uv)
    out[ok] = v.mask[r[ok], c[ok]]
    return out


def _targets(table: CrossViewTable, elevation_set: int, shifts: IntArray, pose_ids: IntArray) -> IntArray:
    """The exemplar (of ``elevation_set``) of each pose id turned by its heading shift."""
    out = np.empty(len(pose_ids), dtype=np.int64)
    for s in np.unique(shifts):
        sel = shifts == s
        out[sel] = table.gather(elevation_set, int(s))[pose_ids[sel]]
    return out


def _score_at(
    view: _View, library: Library, exemplars: IntArray, xy: IntArray, search: int, limit: float
) -> FloatArray:
    """Chamfer distance of exemplars (of the view's set) with their torso centre at canvas positions ``xy``.

    Distances above ``limit`` come back as ``inf``; with ``search``, the best within that many pixels.
    """
    eset = library.sets[view.canvas.elevation_set]
    tau = library.params.tau_px
    # distinct (exemplar, position) pairs are scored once
    h, w = view.canvas.dt.shape
    xs = np.clip(xy[:, 0], -1, w) + 1
    ys = np.clip(xy[:, 1], -1, h) + 1
    key = (exemplars.astype(np.int64) * (h + 2) + ys) * (w + 2) + xs
    uniq, inverse = np.unique(key, return_inverse=True)
    ux = uniq % (w + 2) - 1
    uy = (uniq // (w + 2)) % (h + 2) - 1
    ue = uniq // ((w + 2) * (h + 2))
    best = np.full(len(uniq), np.inf)
    for dy in range(-search, search + 1):
        for dx in range(-search, search + 1):
            d = score_pairs(view.canvas.dt, eset.tpl_ptr, eset.tpl_pts, ue, ux + dx, uy + dy, tau, limit)
            best = np.minimum(best, d)
    out: FloatArray = best[inverse.ravel()]
    return out


@numba.njit(cache=True, nogil=True)
def _expand_kernel(
    groups: IntArray,
    group_ex: IntArray,
    kept: IntArray,
    member_ptr: IntArray,
    members: IntArray,
    n_phi: int,
    n_configs: int,
    shifts: IntArray,
    xy: IntArray,
    pose_ex: Any,
    tpl_ptr: Any,
    tpl_pts: Any,
    dts: Any,
    limits: NDArray[np.float64],
    tau: float,
    stride: int,
    own: NDArray[np.float64],
    out_pose: IntArray,
    out_pos: IntArray,
    out_vs: NDArray[np.float64],
) -> None:
    n_other = limits.shape[0]
    # a memo per other view: an exemplar's distance at the position it was last scored at
    stamp = [np.full(tpl_ptr[o].shape[0] - 1, -1, dtype=np.int64) for o in range(n_other)]
    memo = [np.zeros(tpl_ptr[o].shape[0] - 1) for o in range(n_other)]
    row = 0
    for g in range(groups.shape[0] - 1):
        e = group_ex[g]
        a, b = member_ptr[e], member_ptr[e + 1]
        best_total = np.full(b - a, np.inf)
        # positions outer, poses inner: the memo then serves every pose sharing an exemplar at a position
        for kk in range(groups[g], groups[g + 1]):
            r = kept[kk]
            for q in range(a, b):
                p = members[q]
                k = p // n_configs
                cfg = p % n_configs
                total = own[r]
                for o in range(n_other):
                    t = pose_ex[o][((k + shifts[o, r]) % n_phi) * n_configs + cfg]
                    if stamp[o][t] == r:
                        d = memo[o][t]
                    else:
                        d = min(
                            template_distance(
                                dts[o], tpl_ptr[o], tpl_pts[o], t, xy[o, r, 0], xy[o, r, 1], tau, limits[o], stride
                            ),
                            limits[o],
                        )
                        stamp[o][t] = r
                        memo[o][t] = d
                    total += d
                if total < best_total[q - a]:
                    best_total[q - a] = total
                    out_pos[row + q - a] = r
                    out_pose[row + q - a] = p
                    # the distances of this position, scored again from the memo (exact, cheap)
                    for o in range(n_other):
                        t = pose_ex[o][((k + shifts[o, r]) % n_phi) * n_configs + cfg]
                        out_vs[row + q - a, o] = memo[o][t]
        row += b - a


def _match_groups(kept: IntArray, mi: IntArray) -> tuple[IntArray, IntArray]:
    """CSR of the kept positions (sorted) by match: ``groups`` offsets into ``kept``, and each group's match."""
    m = mi[kept]
    start = np.concatenate([[0], np.flatnonzero(m[1:] != m[:-1]) + 1, [len(kept)]]).astype(np.int64)
    return start, m[start[:-1]]


def _expand(
    kept: IntArray,
    mi: IntArray,
    match_ex: IntArray,
    own: FloatArray,
    eset: Any,
    library: Library,
    other: list[tuple[_View, IntArray, IntArray, float]],
    grid: Any,
    stride: int = 1,
) -> tuple[IntArray, IntArray, FloatArray]:
    """Every pose of every kept match at its best kept depth, scored in the other views (compiled).

    Returns the pose ids, their position (index into the surviving positions) and their distance in
    each other view (clipped at the view's limit); :func:`_expand_reference` is the same in numpy.
    """
    groups, gm = _match_groups(kept, mi)
    group_ex = np.asarray(match_ex, dtype=np.int64)[gm]
    member_ptr = np.asarray(eset.member_ptr, dtype=np.int64)
    n_rows = int((member_ptr[group_ex + 1] - member_ptr[group_ex]).sum())
    n_other = len(other)
    n_pos = len(mi)
    sets = [library.sets[o.canvas.elevation_set] for o, _, _, _ in other]
    shifts = np.zeros((max(n_other, 1), n_pos), dtype=np.int64)
    xy = np.zeros((max(n_other, 1), n_pos, 2), dtype=np.int64)
    for k, (_, xy_o, sh, _) in enumerate(other):
        shifts[k] = sh
        xy[k] = xy_o
    out_pose = np.empty(n_rows, dtype=np.int64)
    out_pos = np.empty(n_rows, dtype=np.int64)
    out_vs = np.empty((n_rows, max(n_other, 1)))
    # numba needs one array type per tuple: an unused placeholder view keeps the tuples non-empty
    first = sets[0] if sets else eset
    pose_ex = tuple(np.asarray(s.pose_exemplar, dtype=np.int32) for s in sets) or (np.asarray(first.pose_exemplar),)
    tptr = tuple(np.asarray(s.tpl_ptr, dtype=np.int64) for s in sets) or (np.asarray(first.tpl_ptr),)
    tpts = tuple(np.asarray(s.tpl_pts, dtype=np.int16) for s in sets) or (np.asarray(first.tpl_pts),)
    dts = tuple(np.asarray(o.canvas.dt, dtype=np.float32) for o, _, _, _ in other) or (np.zeros((1, 1), np.float32),)
    limits = np.array([lim for _, _, _, lim in other], dtype=np.float64)
    _expand_kernel(
        groups,
        group_ex,
        np.asarray(kept, dtype=np.int64),
        member_ptr,
        np.asarray(eset.members, dtype=np.int64),
        grid.n_phi,
        grid.n_configs,
        shifts,
        xy,
        pose_ex,
        tptr,
        tpts,
        dts,
        limits,
        float(library.params.tau_px),
        int(stride),
        np.asarray(own, dtype=np.float64),
        out_pose,
        out_pos,
        out_vs,
    )
    return out_pose, out_pos, out_vs[:, :n_other]


def _expand_reference(
    kept: IntArray,
    mi: IntArray,
    match_ex: IntArray,
    own: FloatArray,
    eset: Any,
    library: Library,
    table: CrossViewTable,
    other: list[tuple[_View, IntArray, IntArray, float]],
    grid: Any,
    search: int = 0,
) -> tuple[IntArray, IntArray, FloatArray]:
    """:func:`_expand` in numpy (and with a local search of ``search`` pixels in the other views)."""
    ex = np.asarray(match_ex)[mi[kept]]
    counts = eset.member_ptr[ex + 1] - eset.member_ptr[ex]
    rep = np.repeat(kept, counts)
    starts = np.repeat(eset.member_ptr[ex], counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pose_ids = np.asarray(eset.members)[starts + within].astype(np.int64)
    vs = np.zeros((len(pose_ids), len(other)))
    for k, (o, xy, sh, limit) in enumerate(other):
        tgt = _targets(table, o.canvas.elevation_set, sh[rep], pose_ids)
        vs[:, k] = np.minimum(_score_at(o, library, tgt, xy[rep], search, limit), limit)
    total = own[rep] + vs.sum(axis=1)
    key = mi[rep] * grid.n_poses + pose_ids
    order = np.lexsort((total, key))
    first = np.concatenate([[True], key[order][1:] != key[order][:-1]])
    sel = order[first]
    return pose_ids[sel], rep[sel], vs[sel]


def _person_candidates(
    views: list[_View],
    all_views: list[PersonView | None],
    rig: Rig,
    library: Library,
    table: CrossViewTable,
    config: HypothesisConfig,
    root: FloatArray,
) -> tuple[list[dict[str, NDArray[Any]]], dict[str, Any]]:
    grid = library.grid
    n_cams = len(rig.cameras)
    parts: list[dict[str, NDArray[Any]]] = []
    stats: dict[str, Any] = {}
    for v in views:
        t0, c0 = time.perf_counter(), time.process_time()
        m = match_canvas(
            v.canvas, library, config.n_best, config.threshold_scale, config.max_frontier, config.positions_per_node
        )
        t_match, c_match = time.perf_counter() - t0, time.process_time() - c0
        eset = library.sets[v.canvas.elevation_set]
        entry: dict[str, Any] = {
            "elevation_set": v.canvas.elevation_set,
            "elevation_deg": math.degrees(v.canvas.elevation),
            "matches": len(m.exemplars),
            "evaluations": m.evaluations,
            "nodes_visited": m.nodes_visited,
            "ms_match": 1000 * t_match,
            "cpu_ms_match": 1000 * c_match,
        }
        stats[v.camera.name] = entry
        if len(m.exemplars) == 0:
            entry["ms_total"], entry["cpu_ms_total"] = 1000 * t_match, 1000 * c_match
            continue
        cam = v.camera
        px = v.canvas.to_image(np.stack([m.x, m.y], axis=1).astype(np.float64))
        z0 = float(cam.depth(root)[0])
        others = [o for o in views if o.rig_index != v.rig_index]
        fg_views = [pv for k, pv in enumerate(all_views) if pv is not None and k != v.rig_index and pv.visible]
        if fg_views:
            depths = z0 + np.arange(-config.depth_range_m, config.depth_range_m + 1e-9, config.depth_step_m)
        else:
            depths = np.array([z0])
        depths = depths[depths > 0.1]
        xy_n = cam.pixels_to_normalized(px)
        # (matches, depths, 3) world points along each match's ray
        Xc = np.concatenate(
            [
                xy_n[:, None, :] * depths[None, :, None],
                np.broadcast_to(depths[None, :, None], (len(px), len(depths), 1)),
            ],
            axis=2,
        )
        X = (Xc - cam.t) @ cam.R
        flat = X.reshape(-1, 3)
        if fg_views:
            need = (
                len(fg_views)
                if config.min_foreground_views is None
                else min(config.min_foreground_views, len(fg_views))
            )
            votes = np.zeros(len(flat), dtype=np.int64)
            for pv in fg_views:
                votes += _on_foreground(pv, rig[pv.camera], rig[pv.camera].project(flat))
            ok = votes >= need
        else:
            ok = np.ones(len(flat), dtype=bool)
        mi, di = np.divmod(np.flatnonzero(ok), len(depths))
        entry["positions"] = int(ok.sum())
        if mi.size == 0:
            entry["ms_total"] = 1000 * (time.perf_counter() - t0)
            entry["cpu_ms_total"] = 1000 * (time.process_time() - c0)
            continue
        P = X[mi, di]
        own = m.scores[mi]
        # per other view: where each surviving position falls on its canvas, and the heading shift there
        other = []
        if config.cross_view:
            for o in others:
                xy = np.rint(o.canvas.to_canvas(o.camera.project(P))).astype(np.int64)
                o_set = o.canvas.elevation_set
                limit = config.cross_view_limit * leaf_quantile(library, o_set)
                other.append((o, xy, table.shifts(v.rig_index, o.rig_index, P), limit))
        if other and config.depths_per_match > 0:
            # the depths of a match are ranked with its exemplar's own pose; its best few are expanded
            rep_pose = np.asarray(eset.ex_pose)[m.exemplars[mi]]
            total = own.copy()
            for o, xy, sh, limit in other:
                tgt = _targets(table, o.canvas.elevation_set, sh, rep_pose)
                total += np.minimum(_score_at(o, library, tgt, xy, config.cross_view_search_px, limit), limit)
            order = np.lexsort((total, mi))
            start = np.concatenate([[0], np.flatnonzero(mi[order][1:] != mi[order][:-1]) + 1])
            rank = np.arange(order.size) - np.repeat(start, np.diff(np.concatenate([start, [order.size]])))
            kept = np.sort(order[rank < config.depths_per_match])
        else:
            kept = np.arange(len(mi))
        entry["positions_expanded"] = int(kept.size)
        # expand every kept (match, depth) into the poses its exemplar groups, score them in the other views,
        # and keep each pose's best depth
        if config.cross_view_search_px == 0:
            pose_ids, best_pos, vs_other = _expand(
                kept, mi, m.exemplars, own, eset, library, other, grid, config.cross_view_point_stride
            )
        else:
            pose_ids, best_pos, vs_other = _expand_reference(
                kept, mi, m.exemplars, own, eset, library, table, other, grid, config.cross_view_search_px
            )
        vs = np.full((len(pose_ids), n_cams), np.nan)
        vs[:, v.rig_index] = own[best_pos]
        for k, (o, _, _, _) in enumerate(other):
            vs[:, o.rig_index] = vs_other[:, k]
        score = np.nanmean(vs, axis=1)
        sel = np.arange(len(pose_ids))
        if sel.size > config.max_candidates:
            sel = np.argsort(score, kind="stable")[: config.max_candidates]
        pts3 = P[best_pos]
        trip_m = mi[best_pos]
        entry["candidates"] = len(pose_ids)
        parts.append(
            {
                "pose_id": pose_ids[sel],
                "azimuth": np.full(len(sel), v.canvas.azimuth),
                "roots": pts3[sel],
                "scores": score[sel],
                "view_scores": vs[sel],
                "source_view": np.full(len(sel), v.rig_index, dtype=np.int64),
                "exemplar": m.exemplars[trip_m[sel]].astype(np.int64),
            }
        )
        entry["ms_total"] = 1000 * (time.perf_counter() - t0)
        entry["cpu_ms_total"] = 1000 * (time.process_time() - c0)
    return parts, stats


def person_views(
    frame: FramePreprocess, person: int, root: FloatArray, rig: Rig, library: Library, config: HypothesisConfig
) -> tuple[list[PersonView | None], list[_View], dict[str, str]]:
    """The views of one person that single-view matching uses, each with its canvas.

    Returns
    -------
    pviews : list of PersonView or None
        Per rig camera, the person's view (None where the frame has none).
    usable : list of _View
        The views matched: visible, in front of the camera, near an elevation set of the library and
        with at least ``config.min_edges`` edge pixels on the canvas.
    skipped : dict of camera name to str
        Why each other view was left out.

    Raises
    ------
    ValueError
        When a view names a camera the rig does not have.
    """
    names = rig.names
    max_err = math.radians(config.max_elevation_error_deg)
    pviews: list[PersonView | None] = [None] * len(names)
    usable: list[_View] = []
    skipped: dict[str, str] = {}
    for pv in frame.views_of(person):
        if pv.camera not in names:
            raise ValueError(f"frame view names camera {pv.camera!r}, the rig has {', '.join(names)}")
        k = names.index(pv.camera)
        pviews[k] = pv
        cam = rig.cameras[k]
        if not pv.visible or pv.bbox[2] == 0 or pv.bbox[3] == 0:
            skipped[pv.camera] = "not visible"
            continue
        if cam.depth(root)[0] <= 0.1:
            skipped[pv.camera] = "person behind the camera"
            continue
        _, el = viewer_angles(cam, root)
        eset, err = library.nearest_set(el)
        if abs(err) > max_err:
            skipped[pv.camera] = (
                f"elevation {math.degrees(el):.1f} deg is {math.degrees(abs(err)):.1f} deg from the library's "
                "nearest exemplar set"
            )
            continue
        scale = None
        if config.scale_source == "preprocess":
            scale = pv.scale * library.pixels_per_metre / config.preprocess_pixels_per_metre
        window = (config.search_radius_m, config.search_vertical_m)
        canvas = make_canvas(_edge_pixels(pv, config.mask_edges), cam, root, library, window, scale, eset)
        if canvas.n_edges < config.min_edges:
            skipped[pv.camera] = f"{canvas.n_edges} edge pixels"
            continue
        usable.append(_View(k, cam, pv, canvas))
    return pviews, usable, skipped


def generate_candidates(
    frame: FramePreprocess, rig: Rig, library: Library, config: HypothesisConfig
) -> dict[int, Candidates]:
    """Candidate 3D poses of every person of a pre-processed frame.

    Parameters
    ----------
    frame : FramePreprocess
        People (root estimates) and, per person and camera, ROI, scale, improved mask and edges.
    rig : Rig
        The calibration the frame was taken with (camera names as in ``frame.views``).
    library : Library
    config : HypothesisConfig

    Returns
    -------
    dict of int to Candidates
        Per person id, candidates best first (at most ``config.max_candidates``).

    Raises
    ------
    ValueError
        When a view names a camera the rig does not have.
    """
    table = cross_view_table(rig, library)
    out: dict[int, Candidates] = {}
    for det in frame.people:
        t0 = time.perf_counter()
        root = np.asarray(det.position, dtype=np.float64)
        pviews, usable, skipped = person_views(frame, det.id, root, rig, library, config)
        parts, stats = _person_candidates(usable, pviews, rig, library, table, config, root)
        stats = {"views": stats, "skipped": skipped}
        if not parts:
            stats["ms_total"] = 1000 * (time.perf_counter() - t0)
            out[det.id] = Candidates.empty(len(rig.names), stats)
            continue
        cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        order = np.lexsort((cat["source_view"], cat["scores"]))[: config.max_candidates]
        poses = library.grid.poses(cat["pose_id"][order])
        poses[:, 0] = wrap_angle(poses[:, 0] + cat["azimuth"][order])
        stats["ms_total"] = 1000 * (time.perf_counter() - t0)
        out[det.id] = Candidates(
            poses=poses,
            roots=cat["roots"][order],
            scores=cat["scores"][order],
            view_scores=cat["view_scores"][order],
            source_view=cat["source_view"][order],
            exemplar=cat["exemplar"][order],
            stats=stats,
        )
    return out
