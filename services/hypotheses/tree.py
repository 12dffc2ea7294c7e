"""The 4-level template tree (Gavrila & Philomin 1999) and its coarse-to-fine traversal.

Building (bottom-up)
--------------------
The leaves are the exemplars. Each level above is a partition of the level below: its items are
clustered (k-means on their distance-image descriptors, ``ceil(n / branching)`` clusters), and
each cluster's prototype is its chamfer medoid, whose template the node matches with.

Matching (top-down)
-------------------
The roots are tried at every position of a grid with the first level's step over the search
window. A node whose chamfer distance at a position is at most its level's threshold passes its
children on, to be tried at that position and its 8 neighbours at the next level's (finer) step;
search below the other nodes is discontinued. The leaves reached are ranked by their best distance.
:func:`match_brute_force` (every leaf at every position) is the reference for the tree's recall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from services.hypotheses.chamfer import (
    _int_array,
    best_in_window,
    check_templates,
    score_pairs,
    template_distance,
)
from services.hypotheses.cluster import kmeans, medoid

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class TreeArrays:
    """A template tree: ``level_ptr (5,)``, ``node_tpl``, ``child_ptr``, ``children`` (see the library format)."""

    level_ptr: IntArray
    node_tpl: IntArray
    child_ptr: IntArray
    children: IntArray
    radii: FloatArray
    """Largest symmetric chamfer distance (pixels) from each node's prototype to its children's templates."""

    def parents(self) -> IntArray:
        """(n_nodes,) the parent of each node (-1 for the roots)."""
        out = np.full(self.node_tpl.shape[0], -1, dtype=np.int64)
        for n in range(self.node_tpl.shape[0]):
            out[self.children[self.child_ptr[n] : self.child_ptr[n + 1]]] = n
        return out


def auto_branching(n_leaves: int, levels: int = 4) -> int:
    """``ceil(n ** (1 / levels))``, at least 2."""
    return max(2, math.ceil(n_leaves ** (1.0 / levels) - 1e-9))


def build_tree(
    descriptors: NDArray[np.float32],
    dts: NDArray[np.uint8],
    ptr: IntArray,
    pts: NDArray[np.int16],
    cx: int,
    cy: int,
    branching: int,
    seed: int,
    levels: int = 4,
) -> TreeArrays:
    """Cluster ``N`` exemplar templates into a ``levels``-level tree.

    Parameters
    ----------
    descriptors : (N, d) float32
        Descriptors of the exemplars (PCA coordinates).
    dts : (N, H, W) uint8
        Quantised distance images of the exemplars.
    ptr, pts : CSR exemplar templates
    cx, cy : int
        Reference pixel of the distance images.
    branching : int
    seed : int

    Returns
    -------
    TreeArrays
        Node ids are level by level from the roots; the last level is the exemplars in order.
    """
    n = len(descriptors)
    if n == 0:
        raise ValueError("cannot build a template tree without exemplars")
    # per level, from the leaves up: template of each item, descriptor rows, and the children lists
    items_tpl = np.arange(n, dtype=np.int64)
    items_desc = descriptors
    built: list[tuple[IntArray, list[IntArray], FloatArray]] = []
    for level in range(levels - 1):
        k = max(1, math.ceil(len(items_tpl) / branching))
        labels = kmeans(items_desc, k, seed + level)
        order = np.argsort(labels, kind="stable")
        bounds = np.searchsorted(labels[order], np.arange(labels.max() + 2))
        node_tpl = np.empty(len(bounds) - 1, dtype=np.int64)
        radii = np.empty(len(bounds) - 1)
        groups: list[IntArray] = []
        proto_rows = np.empty(len(bounds) - 1, dtype=np.int64)
        for c in range(len(bounds) - 1):
            members = order[bounds[c] : bounds[c + 1]]
            tpl = items_tpl[members]
            m, r = medoid(dts[tpl], ptr, pts, tpl, cx, cy)
            node_tpl[c] = tpl[m]
            proto_rows[c] = members[m]
            radii[c] = r
            groups.append(members)
        built.append((node_tpl, groups, radii))
        items_tpl = node_tpl
        items_desc = items_desc[proto_rows]
    # lay the levels out from the roots down: level sizes, then each node's children as global ids
    sizes = [len(b[0]) for b in reversed(built)] + [n]
    level_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    node_tpl_all = np.concatenate([b[0] for b in reversed(built)] + [np.arange(n, dtype=np.int64)])
    radii_all = np.concatenate([b[2] for b in reversed(built)] + [np.zeros(n)])
    child_counts = np.zeros(level_ptr[-1], dtype=np.int64)
    children: list[IntArray] = []
    for depth, (_, groups, _) in enumerate(reversed(built)):
        below = level_ptr[depth + 1]
        for c, g in enumerate(groups):
            child_counts[level_ptr[depth] + c] = len(g)
            children.append(below + np.sort(g))
    child_ptr = np.concatenate([[0], np.cumsum(child_counts)]).astype(np.int64)
    return TreeArrays(
        level_ptr=level_ptr,
        node_tpl=node_tpl_all,
        child_ptr=child_ptr,
        children=np.concatenate(children).astype(np.int64) if children else np.zeros(0, dtype=np.int64),
        radii=radii_all,
    )


@dataclass(frozen=True)
class TreeMatch:
    """The result of matching one view.

    Attributes
    ----------
    exemplars : (n,) int64
        Best exemplars, best first.
    scores : (n,) float64, pixels
        Their chamfer distances.
    x, y : (n,) int64
        Their best reference-point positions in the canvas.
    evaluations : int
        Template-position pairs scored (all levels).
    nodes_visited : int
        Distinct tree nodes scored at least once.
    per_level : tuple of (evaluations, survivors) per level
    """

    exemplars: IntArray
    scores: FloatArray
    x: IntArray
    y: IntArray
    evaluations: int
    nodes_visited: int
    per_level: tuple[tuple[int, int], ...]


def grid_offsets(radius: int, step: int) -> IntArray:
    """Offsets ``-k*step .. k*step`` with ``k = floor(radius / step)``."""
    k = radius // step
    out: IntArray = np.arange(-k, k + 1, dtype=np.int64) * step
    return out


def as_radii(radius: int | tuple[int, int]) -> tuple[int, int]:
    """``(rx, ry)`` from one radius or a pair."""
    if isinstance(radius, tuple):
        return int(radius[0]), int(radius[1])
    return int(radius), int(radius)


def reach(radius: int, steps: tuple[int, ...]) -> int:
    """How far from the window centre the leaves can be placed: the first grid's extent plus each finer step."""
    return int(grid_offsets(radius, steps[0])[-1] + sum(steps[1:]))


def match_tree_reference(
    dt: NDArray[np.float32],
    centre: tuple[int, int],
    radius: int | tuple[int, int],
    level_ptr: IntArray,
    node_tpl: IntArray,
    child_ptr: IntArray,
    children: IntArray,
    tpl_ptr: IntArray,
    tpl_pts: NDArray[np.int16],
    thresholds: FloatArray,
    steps: tuple[int, ...],
    tau: float,
    n_best: int,
    max_frontier: int = 20000,
    positions_per_node: int = 1,
) -> TreeMatch:
    """Top-down traversal of a template tree over translations of the search window (plain numpy).

    :func:`match_tree` is the same traversal compiled; this is its reference, and the only one for
    ``positions_per_node = 0``.

    Parameters
    ----------
    dt : (H, W) float32
        Distance transform of the canvas.
    centre : (x, y)
        Window centre (the predicted reference point) in the canvas.
    radius : int or (rx, ry), pixels
        Half size of the first level's position grid (horizontal, vertical).
    thresholds : (levels,) float, pixels
        A node passes its children on where its distance is at most its level's threshold (the
        leaf level's threshold, usually ``inf``, drops leaves above it from the ranking).
    steps : per-level translation steps, coarse to fine
    tau : chamfer truncation, pixels
    n_best : int
        Leaves to return.
    max_frontier : int
        At most this many node-position pairs (the best) pass on from one level to the next.
    positions_per_node : int
        Of the positions where a node passes, its best this many pass on (0: all); the children
        then refine each locally (a node passing at neighbouring positions would otherwise hand its
        children the same neighbourhood several times over).
    """
    levels = len(level_ptr) - 1
    xc, yc = int(centre[0]), int(centre[1])
    rx, ry = as_radii(radius)
    roots = np.arange(level_ptr[0], level_ptr[1], dtype=np.int64)
    gx, gy = np.meshgrid(grid_offsets(rx, int(steps[0])), grid_offsets(ry, int(steps[0])), indexing="xy")
    nodes = np.repeat(roots, gx.size)
    xs = np.tile(xc + gx.ravel(), roots.size)
    ys = np.tile(yc + gy.ravel(), roots.size)
    evaluations = 0
    visited = np.zeros(int(level_ptr[-1]), dtype=bool)
    per_level = []
    height, width = dt.shape
    for level in range(levels):
        thr = float(thresholds[level])
        d = score_pairs(dt, tpl_ptr, tpl_pts, node_tpl[nodes], xs, ys, tau, limit=thr)
        evaluations += int(nodes.size)
        visited[nodes] = True
        keep = np.flatnonzero(d <= thr)
        if positions_per_node > 0 and level < levels - 1 and keep.size:
            o = keep[np.lexsort((d[keep], nodes[keep]))]
            start = np.concatenate([[0], np.flatnonzero(nodes[o][1:] != nodes[o][:-1]) + 1])
            rank = np.arange(o.size) - np.repeat(start, np.diff(np.concatenate([start, [o.size]])))
            keep = np.sort(o[rank < positions_per_node])
        if level < levels - 1 and keep.size > max_frontier:
            keep = keep[np.argsort(d[keep], kind="stable")[:max_frontier]]
        per_level.append((int(nodes.size), int(keep.size)))
        if level == levels - 1:
            break
        nodes, xs, ys = nodes[keep], xs[keep], ys[keep]
        if nodes.size == 0:
            break
        counts = child_ptr[nodes + 1] - child_ptr[nodes]
        parent_rep = np.repeat(np.arange(nodes.size), counts)
        starts = np.repeat(child_ptr[nodes], counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        kids = children[starts + within]
        s = int(steps[level + 1])
        off = np.array([(dx, dy) for dy in (-s, 0, s) for dx in (-s, 0, s)], dtype=np.int64)
        nodes = np.repeat(kids, len(off))
        xs = np.repeat(xs[parent_rep], len(off)) + np.tile(off[:, 0], kids.size)
        ys = np.repeat(ys[parent_rep], len(off)) + np.tile(off[:, 1], kids.size)
        # the same node reached from neighbouring parent positions is scored once per position
        key = (nodes * (height + 64) + (ys + 32)) * (width + 64) + (xs + 32)
        _, first = np.unique(key, return_index=True)
        first.sort()
        nodes, xs, ys = nodes[first], xs[first], ys[first]
    if level == levels - 1 and keep.size:
        leaf = nodes[keep] - level_ptr[levels - 1]
        dk, xk, yk = d[keep], xs[keep], ys[keep]
        order = np.lexsort((xk, yk, dk, leaf))
        leaf, dk, xk, yk = leaf[order], dk[order], xk[order], yk[order]
        first_of_leaf = np.concatenate([[True], leaf[1:] != leaf[:-1]])
        leaf, dk, xk, yk = leaf[first_of_leaf], dk[first_of_leaf], xk[first_of_leaf], yk[first_of_leaf]
        best = np.lexsort((leaf, dk))[:n_best]
        return TreeMatch(leaf[best], dk[best], xk[best], yk[best], evaluations, int(visited.sum()), tuple(per_level))
    empty = np.zeros(0, dtype=np.int64)
    return TreeMatch(empty, np.zeros(0), empty, empty, evaluations, int(visited.sum()), tuple(per_level))


def match_brute_force(
    dt: NDArray[np.float32],
    centre: tuple[int, int],
    half: int | tuple[int, int],
    tpl_ptr: IntArray,
    tpl_pts: NDArray[np.int16],
    tau: float,
    n_best: int,
) -> TreeMatch:
    """Every exemplar at every position within ``half`` pixels (or ``(hx, hy)``) of ``centre`` (step 1)."""
    n = len(tpl_ptr) - 1
    tpl = np.arange(n, dtype=np.int64)
    xc, yc = int(centre[0]), int(centre[1])
    hx, hy = as_radii(half)
    best, bx, by = best_in_window(dt, tpl_ptr, tpl_pts, tpl, (xc - hx, xc + hx, yc - hy, yc + hy), tau)
    order = np.lexsort((tpl, best))[:n_best]
    area = (2 * hx + 1) * (2 * hy + 1)
    return TreeMatch(tpl[order], best[order], bx[order], by[order], n * area, n, ((n * area, n),))


@numba.njit(cache=True, nogil=True)
def _keep_best(
    d: NDArray[np.float64], xs: IntArray, ys: IntArray, count: int, thr: float, k: int, out: IntArray
) -> int:
    """Indices (in evaluation order) of the best ``k`` of ``count`` positions at or below ``thr``."""
    m = 0
    for i in range(count):
        if d[i] <= thr:
            out[m] = i
            m += 1
    if m <= k:
        return m
    order = np.argsort(d[out[:m]], kind="mergesort")[:k]
    sel = np.sort(out[:m][order])
    for i in range(k):
        out[i] = sel[i]
    return k


@numba.njit(cache=True, nogil=True)
def _heap_push(heap: NDArray[np.float64], n: int, cap: int, value: float) -> int:
    """Keep the ``cap`` smallest values in a max-heap ``heap[:n]``; returns the new size."""
    if n < cap:
        i = n
        heap[i] = value
        while i > 0:
            parent = (i - 1) // 2
            if heap[parent] >= heap[i]:
                break
            heap[parent], heap[i] = heap[i], heap[parent]
            i = parent
        return n + 1
    if value >= heap[0]:
        return n
    heap[0] = value
    i = 0
    while True:
        left, right, big = 2 * i + 1, 2 * i + 2, i
        if left < n and heap[left] > heap[big]:
            big = left
        if right < n and heap[right] > heap[big]:
            big = right
        if big == i:
            return n
        heap[big], heap[i] = heap[i], heap[big]
        i = big


@numba.njit(cache=True, nogil=True)
def _traverse(
    dt: NDArray[np.float32],
    xc: int,
    yc: int,
    gx: IntArray,
    gy: IntArray,
    level_ptr: IntArray,
    node_tpl: IntArray,
    child_ptr: IntArray,
    children: IntArray,
    tpl_ptr: IntArray,
    tpl_pts: NDArray[np.int16],
    thr: NDArray[np.float64],
    steps: IntArray,
    tau: float,
    ppn: int,
    max_frontier: int,
    n_best: int,
    leaf_d: NDArray[np.float64],
    leaf_x: IntArray,
    leaf_y: IntArray,
    per_level: IntArray,
    visited: NDArray[np.bool_],
) -> None:
    levels = level_ptr.shape[0] - 1
    n_gx = gx.shape[0]
    n_gy = gy.shape[0]
    # the n_best smallest leaf distances so far (a max-heap)
    heap = np.empty(max(1, n_best))
    heap_n = 0
    # scratch for one node's positions
    cap_pos = max(n_gx * n_gy, 9 * ppn)
    pd = np.empty(cap_pos)
    px = np.empty(cap_pos, dtype=np.int64)
    py = np.empty(cap_pos, dtype=np.int64)
    sel = np.empty(cap_pos, dtype=np.int64)
    # level 0: every root at every grid position
    n_roots = level_ptr[1] - level_ptr[0]
    fn = np.empty(n_roots * ppn, dtype=np.int64)
    fx = np.empty(n_roots * ppn, dtype=np.int64)
    fy = np.empty(n_roots * ppn, dtype=np.int64)
    fd = np.empty(n_roots * ppn)
    k = 0
    evals = 0
    for node in range(level_ptr[0], level_ptr[1]):
        visited[node] = True
        c = 0
        best = np.inf
        for iy in range(n_gy):
            for ix in range(n_gx):
                px[c] = xc + gx[ix]
                py[c] = yc + gy[iy]
                limit = min(thr[0], best) if ppn == 1 else thr[0]
                pd[c] = template_distance(dt, tpl_ptr, tpl_pts, node_tpl[node], px[c], py[c], tau, limit)
                if pd[c] < best:
                    best = pd[c]
                c += 1
        evals += c
        m = _keep_best(pd, px, py, c, thr[0], ppn, sel)
        for i in range(m):
            fn[k] = node
            fx[k] = px[sel[i]]
            fy[k] = py[sel[i]]
            fd[k] = pd[sel[i]]
            k += 1
    per_level[0, 0] = evals
    for level in range(1, levels):
        # cap the frontier handed down
        if k > max_frontier:
            order = np.sort(np.argsort(fd[:k], kind="mergesort")[:max_frontier])
            fn[:max_frontier] = fn[order]
            fx[:max_frontier] = fx[order]
            fy[:max_frontier] = fy[order]
            fd[:max_frontier] = fd[order]
            k = max_frontier
        per_level[level - 1, 1] = k
        last = level == levels - 1
        s = steps[level]
        total_kids = 0
        i = 0
        while i < k:
            j = i
            while j < k and fn[j] == fn[i]:
                j += 1
            total_kids += child_ptr[fn[i] + 1] - child_ptr[fn[i]]
            i = j
        nn = np.empty(max(1, total_kids * ppn), dtype=np.int64)
        nx = np.empty_like(nn)
        ny = np.empty_like(nn)
        nd = np.empty(nn.shape[0])
        k2 = 0
        evals = 0
        survivors = 0
        i = 0
        while i < k:
            j = i
            while j < k and fn[j] == fn[i]:
                j += 1
            parent = fn[i]
            for ci in range(child_ptr[parent], child_ptr[parent + 1]):
                child = children[ci]
                visited[child] = True
                c = 0
                best = np.inf
                for p in range(i, j):
                    for dy in (-s, 0, s):
                        for dx in (-s, 0, s):
                            x = fx[p] + dx
                            y = fy[p] + dy
                            dup = False
                            for q in range(c):
                                if px[q] == x and py[q] == y:
                                    dup = True
                                    break
                            if dup:
                                continue
                            # exact pruning: with one position kept per node, a position worse than the node's
                            # best so far cannot be kept; a leaf worse than the n-th best leaf cannot be ranked
                            limit = thr[level]
                            if ppn == 1 or last:
                                limit = min(limit, best)
                            if last and heap_n == n_best:
                                limit = min(limit, heap[0])
                            px[c] = x
                            py[c] = y
                            pd[c] = template_distance(dt, tpl_ptr, tpl_pts, node_tpl[child], x, y, tau, limit)
                            if pd[c] < best:
                                best = pd[c]
                            c += 1
                evals += c
                if last:
                    leaf = child - level_ptr[levels - 1]
                    bd, bx, by = np.inf, 0, 0
                    for q in range(c):
                        if pd[q] <= thr[level] and (
                            pd[q] < bd or (pd[q] == bd and (py[q] < by or (py[q] == by and px[q] < bx)))
                        ):
                            bd, bx, by = pd[q], px[q], py[q]
                        if pd[q] <= thr[level]:
                            survivors += 1
                    leaf_d[leaf] = bd
                    leaf_x[leaf] = bx
                    leaf_y[leaf] = by
                    if bd < np.inf:
                        heap_n = _heap_push(heap, heap_n, n_best, bd)
                else:
                    m = _keep_best(pd, px, py, c, thr[level], ppn, sel)
                    for q in range(m):
                        nn[k2] = child
                        nx[k2] = px[sel[q]]
                        ny[k2] = py[sel[q]]
                        nd[k2] = pd[sel[q]]
                        k2 += 1
            i = j
        per_level[level, 0] = evals
        if last:
            per_level[level, 1] = survivors
            break
        fn, fx, fy, fd = nn, nx, ny, nd
        k = k2
        if k == 0:
            per_level[level, 1] = 0
            break


@numba.njit(cache=True, nogil=True)
def _tree_problem(
    level_ptr: IntArray, node_tpl: IntArray, child_ptr: IntArray, children: IntArray, tpl_ptr: IntArray, n_points: int
) -> int:
    """0 when the arrays form a tree the traversal can walk, else the number of the first problem found.

    Each test reads only what the tests before it made safe to read.
    """
    levels = level_ptr.shape[0] - 1
    n_nodes = node_tpl.shape[0]
    if levels < 1 or level_ptr[0] != 0 or level_ptr[levels] != n_nodes:
        return 1
    for k in range(levels):
        if level_ptr[k + 1] < level_ptr[k]:
            return 1
    n_tpl = tpl_ptr.shape[0] - 1
    for i in range(n_nodes):
        t = node_tpl[i]
        if t < 0 or t >= n_tpl:
            return 2
        if tpl_ptr[t] < 0 or tpl_ptr[t + 1] < tpl_ptr[t] or tpl_ptr[t + 1] > n_points:
            return 3
    if child_ptr.shape[0] != n_nodes + 1 or child_ptr[0] < 0 or child_ptr[n_nodes] > children.shape[0]:
        return 4
    for i in range(n_nodes):
        if child_ptr[i + 1] < child_ptr[i]:
            return 4
    parent = np.zeros(n_nodes, dtype=np.bool_)
    for k in range(levels - 1):
        for j in range(child_ptr[level_ptr[k]], child_ptr[level_ptr[k + 1]]):
            c = children[j]
            if c < level_ptr[k + 1] or c >= level_ptr[k + 2]:
                return 5
            if parent[c]:
                return 6
            parent[c] = True
    return 0


_TREE_PROBLEMS = {
    1: "level_ptr must rise from 0 to the number of nodes",
    2: "node_tpl must name existing templates",
    3: "tpl_ptr must hold non-decreasing offsets into the template points for every node's template",
    4: "child_ptr must hold one more non-decreasing offset than there are nodes, into the children",
    5: "the children of each level but the last must be nodes of the next level",
    6: "a node is the child of more than one parent (children must form a tree)",
}


def check_tree(
    level_ptr: IntArray,
    node_tpl: IntArray,
    child_ptr: IntArray,
    children: IntArray,
    tpl_ptr: IntArray,
    tpl_pts: NDArray[np.int16],
    thresholds: FloatArray,
    steps: tuple[int, ...],
) -> tuple[IntArray, IntArray, IntArray, IntArray, IntArray, NDArray[np.int16], FloatArray, IntArray]:
    """The arrays of a template tree as the compiled traversal takes them, checked.

    Raises ``ValueError`` unless ``level_ptr`` rises from 0 to the node count, every node matches
    with an existing template, the children of each node but the leaves are distinct nodes of the
    next level (each with one parent), and there is one threshold and one step (>= 1) per level.
    """
    lp = _int_array(level_ptr, "level_ptr")
    nt = _int_array(node_tpl, "node_tpl")
    cp = _int_array(child_ptr, "child_ptr")
    ch = _int_array(children, "children")
    tptr, tpts = check_templates(tpl_ptr, tpl_pts)
    problem = _tree_problem(lp, nt, cp, ch, tptr, len(tpts))
    if problem:
        raise ValueError(f"not a template tree: {_TREE_PROBLEMS[problem]}")
    levels = len(lp) - 1
    thr = np.ascontiguousarray(thresholds, dtype=np.float64)
    st = _int_array(np.asarray(steps), "steps")
    if thr.shape != (levels,) or st.shape != (levels,) or np.any(st < 1):
        raise ValueError(f"need {levels} thresholds and {levels} steps >= 1, got {thr.shape[0]} and {st.tolist()}")
    return lp, nt, cp, ch, tptr, tpts, thr, st


def match_tree(
    dt: NDArray[np.float32],
    centre: tuple[int, int],
    radius: int | tuple[int, int],
    level_ptr: IntArray,
    node_tpl: IntArray,
    child_ptr: IntArray,
    children: IntArray,
    tpl_ptr: IntArray,
    tpl_pts: NDArray[np.int16],
    thresholds: FloatArray,
    steps: tuple[int, ...],
    tau: float,
    n_best: int,
    max_frontier: int = 20000,
    positions_per_node: int = 1,
) -> TreeMatch:
    """Top-down traversal of a template tree over translations of the search window (compiled).

    Parameters as :func:`match_tree_reference`, which it equals (tests check this); with
    ``positions_per_node = 0`` (every passing position) it calls the reference.

    Raises
    ------
    ValueError
        When the tree's arrays do not form a tree over existing templates (:func:`check_tree`), or
        ``dt`` is no image, or ``n_best`` or ``max_frontier`` is below 1.
    """
    lp, nt, cp, ch, tptr, tpts, thr, st = check_tree(
        level_ptr, node_tpl, child_ptr, children, tpl_ptr, tpl_pts, thresholds, steps
    )
    if n_best < 1 or max_frontier < 1:
        raise ValueError(f"n_best and max_frontier must be >= 1, got {n_best} and {max_frontier}")
    image = np.ascontiguousarray(dt, dtype=np.float32)
    if image.ndim != 2:
        raise ValueError(f"dt must be a 2-D image, got shape {image.shape}")
    if positions_per_node <= 0:
        return match_tree_reference(
            dt,
            centre,
            radius,
            level_ptr,
            node_tpl,
            child_ptr,
            children,
            tpl_ptr,
            tpl_pts,
            thresholds,
            steps,
            tau,
            n_best,
            max_frontier,
            positions_per_node,
        )
    levels = len(lp) - 1
    n_leaves = int(lp[-1] - lp[-2])
    leaf_d = np.full(n_leaves, np.inf)
    leaf_x = np.zeros(n_leaves, dtype=np.int64)
    leaf_y = np.zeros(n_leaves, dtype=np.int64)
    per_level = np.zeros((levels, 2), dtype=np.int64)
    visited = np.zeros(int(lp[-1]), dtype=np.bool_)
    _traverse(
        image,
        int(centre[0]),
        int(centre[1]),
        grid_offsets(as_radii(radius)[0], int(st[0])),
        grid_offsets(as_radii(radius)[1], int(st[0])),
        lp,
        nt,
        cp,
        ch,
        tptr,
        tpts,
        thr,
        st,
        float(tau),
        int(positions_per_node),
        int(max_frontier),
        int(n_best),
        leaf_d,
        leaf_x,
        leaf_y,
        per_level,
        visited,
    )
    reached = np.flatnonzero(np.isfinite(leaf_d))
    order = reached[np.lexsort((reached, leaf_d[reached]))][:n_best]
    return TreeMatch(
        order.astype(np.int64),
        leaf_d[order],
        leaf_x[order],
        leaf_y[order],
        int(per_level[:, 0].sum()),
        int(visited.sum()),
        tuple((int(a), int(b)) for a, b in per_level),
    )
