"""People from carved voxels: morphology, connected components, ghosts, person tests.

1. A 3D closing (and optional opening) with a 3x3x3 cube cleans the carved voxels.
2. Candidates are the connected components of the voxels whose centres lie at least
   ``body_min_z_m`` above the ground: near the floor, shadows, low objects and the fattening of
   the visual hull around the feet would otherwise bridge people and clutter.
3. A component is cut at its head peaks: local maxima of its height map at least
   ``person_separation_m`` apart, each voxel going to the nearest peak in the floor plane; a cut
   is kept only if every part holds at least ``split_min_fraction`` of the voxels.
4. Ghosts go. With several objects in view, carving also fills regions where the silhouette cone
   of one object in one camera crosses those of other objects in the others. Such a part
   projects, in the cameras whose cones made it, onto pixels that other occupied voxels project
   to as well; a real person has pixels of its own in several cameras. A part with fewer than
   ``ghost_min_views`` cameras in which at least ``ghost_own_fraction`` of its pixels are its own
   is dropped (:func:`remove_ghosts`; the least explained first, then the others are tested
   again). Two views, not one: clutter seen by one camera only is not carved, so a ghost made
   with it looks real in that camera. Testing parts rather than components removes a ghost grown
   onto a person.
5. Phantoms go: where clutter blobs of different cameras (or blobs of objects outside the grid)
   happen to cross, the carving does not explain the blobs that made it. A part needs
   ``ghost_min_views`` cameras in which the occupied voxels cover at least
   ``silhouette_min_coverage`` of the foreground blobs it projects onto (:func:`silhouette_coverage`).
6. The parts of a component that remain are joined again unless the height map dips by at least
   ``split_min_dip_m`` between their peaks (two heads have shoulders or a gap between them; the
   top of a badly carved person is a ridge with bumps) and each peak stands over a torso of its
   own (or the height map is empty somewhere between them): a blob of the floor-plane
   projection of the voxels ``torso_slab_m`` below the lower peak, opened with a disc of
   ``torso_open_m`` so that arms do not join torsos (a raised hand has a peak and a dip, but no
   torso under it).
7. A person is tall enough (``min_person_height_m`` of vertical extent above ``body_min_z_m``),
   reaches high enough but not too high (``min_person_top_m``, ``max_person_top_m``) and is big
   enough (``min_person_volume_m3``). Smaller pieces standing under a person (legs cut off by a
   gap in the masks) join it, and so do the voxels below ``body_min_z_m`` within
   ``foot_margin_m`` of its footprint (its legs and feet), for its bounding box and improved masks.
8. Shape priors on the whole person (body, pieces and feet): its lowest voxel is at most
   ``max_person_bottom_m`` high (a person's visual hull reaches the hips at least, even where the
   legs are lost in a floor of their colour; phantoms where the cones of clutter outside the grid
   cross float above the floor), it holds at most ``max_person_volume_m3`` (a standing person's
   hull from a few views is about 0.1 m^3; clutter seen by all cameras and big phantoms are
   more), and it does not both touch a side of the grid and have its position within
   ``grid_side_margin_m`` of that side (the grid is the area every camera sees plus a margin;
   something cut by its side there stands mostly outside it, a background person or a wall, and
   its cut-off hull says nothing of where it is; a person at the edge of the common area whose
   hull, fattened where fewer cameras see the legs, reaches the side keeps its torso farther in).
9. Detections whose positions are closer than ``merge_distance_m`` in the floor plane are one
   person in pieces: they are joined, keeping the biggest body's position.

Position: the per-axis median of the person's voxels within ``upper_body_m`` below its highest
voxel (the upper body). The median keeps the arms from pulling it sideways; for the 13-DOF model
(torso centre 0.54 m below the top of the head) and for a whole standing person alike it lies
within a few centimetres of the torso centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import VoxelGrid, VoxelLookup
from services.preprocess.results import PersonDetection

BoolGrid = NDArray[np.bool_]

_STRUCT = {6: ndimage.generate_binary_structure(3, 1), 26: ndimage.generate_binary_structure(3, 3)}


@dataclass(frozen=True, eq=False)
class Person:
    """A detection with its voxels.

    Attributes
    ----------
    detection : PersonDetection
    voxels : (M, 3) int array
        Grid indices ``(i, j, k)`` of its voxels.
    """

    detection: PersonDetection
    voxels: NDArray[np.intp]


def _crop(occ: BoolGrid) -> tuple[slice, slice, slice] | None:
    xy = occ.any(axis=2)
    if not xy.any():
        return None
    ii = np.flatnonzero(np.any(xy, axis=1))
    jj = np.flatnonzero(np.any(xy, axis=0))
    kk = np.flatnonzero(occ[ii[0] : ii[-1] + 1, jj[0] : jj[-1] + 1].any(axis=(0, 1)))
    return (slice(ii[0], ii[-1] + 1), slice(jj[0], jj[-1] + 1), slice(kk[0], kk[-1] + 1))


def _shift_or(a: BoolGrid, axis: int, op: str) -> BoolGrid:
    """One step of a 3-wide max (``op = "or"``) or min (``"and"``) filter along ``axis``; outside is empty."""
    lo = [slice(None)] * 3
    hi = [slice(None)] * 3
    lo[axis], hi[axis] = slice(None, -1), slice(1, None)
    out = a.copy()
    if op == "or":
        out[tuple(lo)] |= a[tuple(hi)]
        out[tuple(hi)] |= a[tuple(lo)]
        return out
    out[tuple(lo)] &= a[tuple(hi)]
    out[tuple(hi)] &= a[tuple(lo)]
    first = [slice(None)] * 3
    last = [slice(None)] * 3
    first[axis], last[axis] = slice(0, 1), slice(-1, None)
    out[tuple(first)] = False
    out[tuple(last)] = False
    return out


def dilate_cube(a: BoolGrid, iterations: int = 1) -> BoolGrid:
    """Binary dilation with a 3x3x3 cube, ``iterations`` times (separable; space outside is empty)."""
    for _ in range(iterations):
        for axis in range(3):
            a = _shift_or(a, axis, "or")
    return a


def erode_cube(a: BoolGrid, iterations: int = 1) -> BoolGrid:
    """Binary erosion with a 3x3x3 cube, ``iterations`` times (space outside counts as empty)."""
    for _ in range(iterations):
        for axis in range(3):
            a = _shift_or(a, axis, "and")
    return a


def _clean_dense(sub: BoolGrid, config: PreprocessConfig) -> BoolGrid:
    c, o = config.voxel_close_iterations, config.voxel_open_iterations
    if c:
        sub = erode_cube(dilate_cube(sub, c), c)
    if o:
        sub = dilate_cube(erode_cube(sub, o), o)
    return sub


def clean_voxels(occ: BoolGrid, config: PreprocessConfig) -> BoolGrid:
    """3D closing then opening with a 3x3x3 cube (``voxel_close_iterations``, ``voxel_open_iterations``).

    Works on the bounding box of the occupied voxels, padded, so that the result equals the
    operation on the whole grid with empty space around it (scipy's ``binary_closing`` of the
    padded grid; the tests check this).

    Parameters
    ----------
    occ : (nx, ny, nz) bool array
    """
    c, o = config.voxel_close_iterations, config.voxel_open_iterations
    if c == 0 and o == 0:
        return occ
    box = _crop(occ)
    out = np.zeros_like(occ)
    if box is None:
        return out
    pad = c + o + 1
    sub = _clean_dense(np.pad(occ[box], pad), config)
    starts = [s.start - pad for s in box]
    lo = [max(0, st) for st in starts]
    hi = [min(n, st + sz) for n, st, sz in zip(occ.shape, starts, sub.shape, strict=True)]
    out[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = sub[
        lo[0] - starts[0] : hi[0] - starts[0],
        lo[1] - starts[1] : hi[1] - starts[1],
        lo[2] - starts[2] : hi[2] - starts[2],
    ]
    return out


def voxel_groups(ijk: NDArray[np.intp], config: PreprocessConfig) -> list[NDArray[np.intp]]:
    """Split voxels into groups that neither the 3D morphology nor the labelling can join.

    Voxels are binned into blocks of ``max(4, 2 * voxel_close_iterations + 2)`` voxels per edge and
    the blocks labelled with 26-connectivity: two voxels of different groups are at least a block
    apart, farther than a closing can bridge. Cleaning and labelling each group in its own small
    box then equals doing it on the whole grid, at a fraction of the cost.

    Returns
    -------
    list of (M_g, 3) int arrays
        The voxels of each group.
    """
    if len(ijk) == 0:
        return []
    g = max(4, 2 * config.voxel_close_iterations + 2)
    blk = ijk // g
    lo = blk.min(axis=0)
    blk = blk - lo
    dense = np.zeros(tuple(blk.max(axis=0) + 1), dtype=bool)
    dense[blk[:, 0], blk[:, 1], blk[:, 2]] = True
    labels, n = ndimage.label(dense, structure=_STRUCT[26])
    lab = labels[blk[:, 0], blk[:, 1], blk[:, 2]]
    order = np.argsort(lab, kind="stable")
    bounds = np.searchsorted(lab[order], np.arange(1, n + 2))
    return [ijk[order[bounds[i] : bounds[i + 1]]] for i in range(n)]


def _path_floor(top: NDArray[np.int64], a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """The lowest value of a height map along the straight segment between cells ``a`` and ``b``."""
    n = int(np.ceil(np.hypot(*(b - a)))) + 1
    t = np.linspace(0.0, 1.0, n)
    cells = np.rint(a[None, :] + t[:, None] * (b - a)[None, :]).astype(np.int64)
    return float(top[cells[:, 0], cells[:, 1]].min())


def _top_map(ijk: NDArray[np.intp]) -> tuple[NDArray[np.int64], NDArray[np.intp]]:
    """Height map (highest k per (i, j) column, -1 where empty) over the voxels' bounding box, and its origin."""
    ij0 = ijk[:, :2].min(axis=0)
    n = ijk[:, :2].max(axis=0) - ij0 + 1
    cell = (ijk[:, 0] - ij0[0]) * n[1] + (ijk[:, 1] - ij0[1])
    key = np.sort(cell.astype(np.int64) * (1 << 20) + ijk[:, 2])
    cells = key >> 20
    last = np.empty(len(key), dtype=bool)
    last[:-1] = cells[1:] != cells[:-1]
    last[-1] = True
    top = np.full(int(n[0] * n[1]), -1, dtype=np.int64)
    top[cells[last]] = key[last] & ((1 << 20) - 1)
    return top.reshape(int(n[0]), int(n[1])), ij0


def _split_heads(
    ijk: NDArray[np.intp], grid: VoxelGrid, config: PreprocessConfig
) -> list[tuple[NDArray[np.intp], NDArray[np.float64], int]]:
    """Split one component's voxels at its head peaks (module docstring, step 3, without the dip test).

    Returns
    -------
    list of (voxels, head, head_k)
        Each part's voxels ``(M, 3)``, its peak's ``(i, j)`` (float, grid cells) and height index.
    """
    vs = grid.voxel_size
    top, ij0 = _top_map(ijk)
    sep = config.person_separation_m / vs
    k_peak = int(top.max())
    whole = [(ijk, np.argwhere(top == k_peak).mean(axis=0) + ij0, k_peak)]
    if max(top.shape) < sep:
        return whole
    window = max(3, round(sep) | 1)
    peaks = (top == ndimage.maximum_filter(top, size=window, mode="constant", cval=-1)) & (top >= 0)
    peaks &= top >= (config.min_person_top_m - grid.origin[2]) / vs - 1
    lab, n = ndimage.label(peaks, structure=np.ones((3, 3), dtype=bool))
    if n < 2:
        return whole
    cand = []
    for p in range(1, n + 1):
        cells = np.argwhere(lab == p)
        cand.append((-int(top[cells[0, 0], cells[0, 1]]), p, cells.mean(axis=0)))
    cand.sort(key=lambda c: (c[0], c[1]))
    heads: list[tuple[NDArray[np.float64], int]] = []
    for neg_top, _, xy in cand:
        if all(np.hypot(*(xy - h)) >= sep for h, _ in heads):
            heads.append((xy, -neg_top))
    local = (ijk[:, :2] - ij0).astype(np.float64)
    while len(heads) > 1:
        d = np.stack([np.hypot(local[:, 0] - h[0], local[:, 1] - h[1]) for h, _ in heads], axis=1)
        owner = d.argmin(axis=1)
        counts = np.bincount(owner, minlength=len(heads))
        small = counts < config.split_min_fraction * len(ijk)
        if not small.any():
            return [(ijk[owner == h], heads[h][0] + ij0, heads[h][1]) for h in range(len(heads))]
        heads.pop(int(np.argmin(np.where(small, counts, np.iinfo(np.int64).max))))
    return whole


def _torso_labels(
    ijk: NDArray[np.intp],
    ij0: NDArray[np.intp],
    shape: tuple[int, int],
    k_top: int,
    grid: VoxelGrid,
    config: PreprocessConfig,
) -> NDArray[np.int32]:
    """Floor-plane blobs of the torsos below a head at height index ``k_top``.

    The voxels between ``torso_slab_m`` below the top are projected onto the floor plane, opened
    with a disc of ``torso_open_m`` (arms are thinner than that, torsos are not) and labelled.
    """
    vs = grid.voxel_size
    lo_k = k_top - config.torso_slab_m[1] / vs
    hi_k = k_top - config.torso_slab_m[0] / vs
    sel = ijk[(ijk[:, 2] >= lo_k) & (ijk[:, 2] <= hi_k)]
    plane = np.zeros(shape, dtype=np.uint8)
    plane[sel[:, 0] - ij0[0], sel[:, 1] - ij0[1]] = 1
    d = 2 * round(config.torso_open_m / vs) + 1
    if d > 1:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
        plane = np.asarray(cv2.morphologyEx(plane, cv2.MORPH_OPEN, disc), dtype=np.uint8)
    labels, _ = ndimage.label(plane, structure=np.ones((3, 3), dtype=bool))
    out: NDArray[np.int32] = labels.astype(np.int32)
    return out


def _blob_under(labels: NDArray[np.int32], head: NDArray[np.float64], radius: float) -> int:
    """Label of the blob nearest to a head's floor position within ``radius`` cells (0: none)."""
    cells = np.argwhere(labels > 0)
    if len(cells) == 0:
        return 0
    d = np.hypot(cells[:, 0] - head[0], cells[:, 1] - head[1])
    k = int(np.argmin(d))
    return int(labels[cells[k, 0], cells[k, 1]]) if d[k] <= radius else 0


def _merge_shallow(
    parts: list[tuple[NDArray[np.intp], NDArray[np.float64], int]], grid: VoxelGrid, config: PreprocessConfig
) -> list[NDArray[np.intp]]:
    """Join the parts of one component that are not two people (module docstring, step 5).

    Two parts stay apart only if the height map dips by ``split_min_dip_m`` between their peaks
    and either it is empty somewhere between them (nothing joins them from above) or each peak
    stands over a torso of its own (:func:`_torso_labels`).
    """
    if len(parts) == 1:
        return [parts[0][0]]
    whole = np.concatenate([p[0] for p in parts])
    top, ij0 = _top_map(whole)
    dip = config.split_min_dip_m / grid.voxel_size
    radius = config.torso_open_m / grid.voxel_size + 2
    group = list(range(len(parts)))

    def root(a: int) -> int:
        while group[a] != a:
            a = group[a]
        return a

    for a in range(len(parts)):
        for b in range(a + 1, len(parts)):
            ha, hb = parts[a][1] - ij0, parts[b][1] - ij0
            low = min(parts[a][2], parts[b][2])
            floor = _path_floor(top, ha, hb)
            apart = low - floor >= dip
            if apart and floor >= 0:
                labels = _torso_labels(whole, ij0, top.shape, low, grid, config)
                la, lb = _blob_under(labels, ha, radius), _blob_under(labels, hb, radius)
                apart = la > 0 and lb > 0 and la != lb
            if not apart:
                group[root(b)] = root(a)
    out: dict[int, list[NDArray[np.intp]]] = {}
    for a in range(len(parts)):
        out.setdefault(root(a), []).append(parts[a][0])
    return [np.concatenate(v) for _, v in sorted(out.items())]


def _describe(
    ijk: NDArray[np.intp], body: NDArray[np.intp], grid: VoxelGrid, config: PreprocessConfig
) -> PersonDetection:
    vs = grid.voxel_size
    z_top = float(grid.origin[2] + vs * (body[:, 2].max() + 1))
    centers = grid.centers(body)
    upper_body = centers[centers[:, 2] >= z_top - config.upper_body_m]
    return PersonDetection(
        id=-1,
        position=np.median(upper_body, axis=0),
        lower=grid.origin + vs * ijk.min(axis=0),
        upper=grid.origin + vs * (ijk.max(axis=0) + 1),
        height_m=z_top,
        n_voxels=len(ijk),
    )


def remove_ghosts(
    candidates: list[NDArray[np.intp]],
    occupied: NDArray[np.intp],
    lookup: VoxelLookup,
    config: PreprocessConfig,
    used: int | None = None,
) -> list[NDArray[np.intp]]:
    """Drop the candidates that other occupied voxels explain in all but ``ghost_min_views - 1`` cameras.

    A candidate's pixel in a camera is its own when no other occupied voxel projects there; a
    camera counts for it when at least ``ghost_own_fraction`` of its pixels there are its own.
    Only the cameras the carving used are asked (a camera left out made no cones, so ghosts and
    people alike have pixels of their own in it), and of ``n`` of them at most ``n - 1``.

    Parameters
    ----------
    candidates : list of (M, 3) int arrays
        Grid indices of each candidate's voxels (disjoint subsets of ``occupied``).
    occupied : (K, 3) int array
        Grid indices of all occupied voxels (they explain pixels even where they are no person:
        clutter, feet).
    lookup : VoxelLookup
    config : PreprocessConfig
    used : int, optional
        Bit mask of the cameras the carving used (default: all).

    Returns
    -------
    list of (M, 3) int arrays
        The candidates kept, in their original order.
    """
    if not candidates or not config.remove_ghosts:
        return candidates
    cams = np.array([c for c in range(lookup.n_cameras) if used is None or used & (1 << c)], dtype=np.intp)
    need_views = max(1, min(config.ghost_min_views, len(cams) - 1))
    shape = lookup.grid.shape
    n_px = int(lookup.offsets[-1])
    everything = lookup.pixel[np.ix_(cams, np.ravel_multi_index(occupied.T, shape))].ravel()
    count = np.bincount(everything[everything >= 0], minlength=n_px)
    # per candidate and camera: the distinct pixels it projects to, and how many of its voxels hit each
    uniq: list[list[NDArray[np.int64]]] = []
    own: list[list[NDArray[np.int64]]] = []
    for cand in candidates:
        px = lookup.pixel[np.ix_(cams, np.ravel_multi_index(cand.T, shape))]
        pairs = [np.unique(row[row >= 0], return_counts=True) for row in px]
        uniq.append([u.astype(np.int64) for u, _ in pairs if len(u)])
        own.append([n.astype(np.int64) for u, n in pairs if len(u)])
    alive = list(range(len(candidates)))
    while alive:
        scores = []
        for a in alive:
            fractions = sorted(
                (float((count[u] == o).mean()) for u, o in zip(uniq[a], own[a], strict=True)), reverse=True
            )
            need = min(need_views, len(fractions))
            scores.append(fractions[need - 1] if need else 0.0)
        worst = int(np.argmin(scores))
        if scores[worst] >= config.ghost_own_fraction:
            break
        gone = alive.pop(worst)
        for u, o in zip(uniq[gone], own[gone], strict=True):
            count[u] -= o
    return [candidates[a] for a in alive]


def silhouette_coverage(
    parts: list[NDArray[np.intp]],
    occupied: NDArray[np.intp],
    lookup: VoxelLookup,
    masks: Sequence[NDArray[np.bool_]],
    used: int | None = None,
) -> NDArray[np.float64]:
    """How much of the foreground blobs each part projects onto the carved voxels explain.

    Per camera, the mask's connected blobs (8-connected) that a part's voxels project onto are
    compared with the projection of all occupied voxels (their pixels, dilated by a 5 x 5 disc to
    close the gaps between voxel centres): the covered fraction of those blobs. The visual hull of
    a real person projects back onto its whole silhouette; a phantom carved where clutter blobs of
    different cameras happen to cross covers only a part of the blobs that made it.

    Parameters
    ----------
    parts : list of (M, 3) int arrays
    occupied : (K, 3) int array
        All occupied voxels.
    lookup : VoxelLookup
    masks : sequence of (h, w) bool arrays
        The raw masks at processing resolution, rig order.
    used : int, optional
        Bit mask of the cameras to measure (default: all).

    Returns
    -------
    (P, C) float array
        NaN where the camera is not measured or the part projects onto no blob.
    """
    n_cam = lookup.n_cameras
    out = np.full((len(parts), n_cam), np.nan)
    if not parts:
        return out
    shape = lookup.grid.shape
    all_flat = np.ravel_multi_index(occupied.T, shape)
    part_flat = [np.ravel_multi_index(p.T, shape) for p in parts]
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    for c in range(n_cam):
        if used is not None and not used & (1 << c):
            continue
        h, w = lookup.shapes[c]
        m8 = np.ascontiguousarray(masks[c], dtype=np.uint8)
        n, labels = cv2.connectedComponents(m8, connectivity=8)
        flat_labels = labels.ravel()
        sizes = np.bincount(flat_labels, minlength=n)
        px = lookup.pixel[c, all_flat]
        px = px[px >= 0] - lookup.offsets[c]
        hit = np.zeros(h * w, dtype=np.uint8)
        hit[px] = 1
        covered = (np.asarray(cv2.dilate(hit.reshape(h, w), disc)) > 0).ravel() & (flat_labels > 0)
        covered_per_blob = np.bincount(flat_labels[covered], minlength=n)
        for a, pf in enumerate(part_flat):
            q = lookup.pixel[c, pf]
            q = q[q >= 0] - lookup.offsets[c]
            labs = flat_labels[q]
            labs = labs[labs > 0]
            if labs.size == 0:
                continue
            share = np.bincount(labs, minlength=n)
            touched = np.flatnonzero(share >= 0.05 * labs.size)
            out[a, c] = covered_per_blob[touched].sum() / sizes[touched].sum()
    return out


def _attach_below(
    bodies: list[NDArray[np.intp]], pieces: list[NDArray[np.intp]], grid: VoxelGrid
) -> list[NDArray[np.intp]]:
    """Join pieces that stand under a person (legs cut off by a gap in the masks) to that person.

    A piece joins the person with the highest top whose floor position lies within 0.3 m of the
    piece's and whose top is at least 0.3 m higher. Bodies are tested like pieces, tallest first.
    """
    vs = grid.voxel_size
    items = sorted(bodies, key=lambda b: -int(b[:, 2].max())) + list(pieces)
    tops = [int(b[:, 2].max()) for b in items]
    centres = [np.median(b[:, :2], axis=0) for b in items]
    n_bodies = len(bodies)
    owner = list(range(len(items)))
    for j in range(len(items)):
        for i in range(min(j, n_bodies)):
            if owner[i] != i:
                continue
            if tops[i] - tops[j] >= 0.3 / vs and np.hypot(*(centres[i] - centres[j])) * vs < 0.3:
                owner[j] = i
                break
    merged: dict[int, list[NDArray[np.intp]]] = {}
    for j, o in enumerate(owner):
        if o < n_bodies:
            merged.setdefault(o, []).append(items[j])
    return [np.concatenate(merged[i]) for i in sorted(merged) if owner[i] == i]


def _plausible(body: NDArray[np.intp], ijk: NDArray[np.intp], grid: VoxelGrid, config: PreprocessConfig) -> bool:
    """The shape priors of a person (its body and all its voxels ``ijk``): module docstring, step 8."""
    vs = grid.voxel_size
    z_bottom = grid.origin[2] + vs * ijk[:, 2].min()
    if z_bottom > config.max_person_bottom_m + 1e-9:
        return False
    if len(ijk) > config.max_person_voxels:
        return False
    if config.grid_side_margin_m > 0:
        pos = (_describe(ijk, body, grid, config).position[:2] - grid.origin[:2]) / vs
        lo, hi = ijk[:, :2].min(axis=0), ijk[:, :2].max(axis=0)
        n = np.asarray(grid.shape[:2])
        margin = config.grid_side_margin_m / vs
        near_lo = (lo <= 0) & (pos < margin)
        near_hi = (hi >= n - 1) & (n - pos < margin)
        if near_lo.any() or near_hi.any():
            return False
    return True


def _merge_close(
    bodies: list[NDArray[np.intp]], persons: list[NDArray[np.intp]], grid: VoxelGrid, config: PreprocessConfig
) -> list[tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Join detections closer than ``merge_distance_m`` in the floor plane into the biggest of them.

    Two people cannot stand that close (and would have merged in the carving anyway); such pairs are
    one person in pieces, a raised hand cut off by a gap in the masks, say. The biggest body keeps
    its position (the pieces would pull it up or sideways); the voxels of all are the person's.

    Returns
    -------
    list of (body, voxels)
    """
    if config.merge_distance_m <= 0 or len(bodies) < 2:
        return list(zip(bodies, persons, strict=True))
    order = sorted(range(len(bodies)), key=lambda b: (-len(bodies[b]), b))
    centres = [_describe(persons[b], bodies[b], grid, config).position[:2] for b in range(len(bodies))]
    kept: list[int] = []
    extra: dict[int, list[NDArray[np.intp]]] = {}
    for b in order:
        near = [a for a in kept if np.hypot(*(centres[a] - centres[b])) < config.merge_distance_m]
        if near:
            extra.setdefault(near[0], []).append(persons[b])
        else:
            kept.append(b)
    return [(bodies[a], np.concatenate([persons[a], *extra.get(a, [])])) for a in sorted(kept)]


def find_people(
    occupied: NDArray[np.bool_] | NDArray[np.integer],
    grid: VoxelGrid,
    config: PreprocessConfig,
    lookup: VoxelLookup | None = None,
    used: int | None = None,
    masks: Sequence[NDArray[np.bool_]] | None = None,
) -> list[Person]:
    """People among the carved voxels (see the module docstring).

    Parameters
    ----------
    occupied : (N,) or (nx, ny, nz) bool array, or (K,) int array
        Carved voxels (flat in grid order, or shaped), or the flat indices of the occupied ones.
    grid : VoxelGrid
    config : PreprocessConfig
    lookup : VoxelLookup, optional
        The grid's projection into the cameras; without it, ghosts are not removed.
    used : int, optional
        Bit mask of the cameras the carving used (:attr:`Carving.used`; default all).
    masks : sequence of (h, w) bool arrays, optional
        The masks that were carved (processing resolution, rig order); with them (and
        ``lookup``), parts that do not explain their silhouettes are dropped (:func:`silhouette_coverage`).

    Returns
    -------
    list of Person
        Ordered by position x, then y; detection ids ``0 ..`` in that order.
    """
    occ_in = np.asarray(occupied)
    flat = occ_in.ravel() if occ_in.dtype.kind in "iu" else np.flatnonzero(occ_in.ravel())
    if flat.size == 0:
        return []
    ijk_all = np.stack(np.unravel_index(flat, grid.shape), axis=1)
    vs = grid.voxel_size
    k_cut = max(0, int(np.ceil((config.body_min_z_m - grid.origin[2]) / vs - 0.5)))
    min_vox = config.min_person_voxels
    pad = config.voxel_close_iterations + config.voxel_open_iterations + 1
    cleaned: list[NDArray[np.intp]] = []
    lowers: list[NDArray[np.intp]] = []
    parts: list[tuple[NDArray[np.intp], NDArray[np.float64], int]] = []
    part_component: list[int] = []
    n_components = 0
    for members in voxel_groups(ijk_all, config):
        if len(members) * 4 < min_vox:
            # clutter far from everything else: no closing makes a person of it, but it explains pixels
            cleaned.append(members)
            continue
        origin = members.min(axis=0) - pad
        size = members.max(axis=0) - origin + 1 + pad
        sub = np.zeros(tuple(size), dtype=bool)
        local = members - origin
        sub[local[:, 0], local[:, 1], local[:, 2]] = True
        sub = _clean_dense(sub, config)
        lo_clip = np.maximum(0, -origin)
        hi_clip = np.minimum(size, np.array(grid.shape) - origin)
        if np.any(lo_clip > 0) or np.any(hi_clip < size):
            # voxels the closing pushed outside the grid do not exist
            inside = np.zeros_like(sub)
            inside[lo_clip[0] : hi_clip[0], lo_clip[1] : hi_clip[1], lo_clip[2] : hi_clip[2]] = True
            sub &= inside
        cleaned.append(np.argwhere(sub) + origin)
        k_local = min(size[2], max(0, k_cut - origin[2]))
        lowers.append(np.argwhere(sub[:, :, :k_local]) + origin)
        upper = sub.copy()
        upper[:, :, :k_local] = False
        labels, n = ndimage.label(upper, structure=_STRUCT[config.connectivity])
        if n == 0:
            continue
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        for lab, sl in enumerate(ndimage.find_objects(labels), start=1):
            if sl is None or sizes[lab] < min_vox:
                continue
            ijk = np.argwhere(labels[sl] == lab) + np.array([s.start for s in sl]) + origin
            n_components += 1
            for part in _split_heads(ijk, grid, config):
                parts.append(part)
                part_component.append(n_components)
    if lookup is not None and parts:
        kept = {id(v) for v in remove_ghosts([p[0] for p in parts], np.concatenate(cleaned), lookup, config, used)}
        part_component = [c for p, c in zip(parts, part_component, strict=True) if id(p[0]) in kept]
        parts = [p for p in parts if id(p[0]) in kept]
    if lookup is not None and masks is not None and parts and config.silhouette_min_coverage > 0:
        cov = silhouette_coverage([p[0] for p in parts], np.concatenate(cleaned), lookup, masks, used)
        cams = int(np.sum(np.isfinite(cov).any(axis=0)))
        need = max(1, min(config.ghost_min_views, cams - 1))
        good = (np.nan_to_num(cov, nan=0.0) >= config.silhouette_min_coverage).sum(axis=1) >= need
        part_component = [c for c, g in zip(part_component, good, strict=True) if g]
        parts = [p for p, g in zip(parts, good, strict=True) if g]
    bodies: list[NDArray[np.intp]] = []
    pieces: list[NDArray[np.intp]] = []
    for lab in sorted(set(part_component)):
        group_parts = [p for p, c in zip(parts, part_component, strict=True) if c == lab]
        for body in _merge_shallow(group_parts, grid, config):
            z_top = grid.origin[2] + vs * (body[:, 2].max() + 1)
            z_bottom = grid.origin[2] + vs * body[:, 2].min()
            if (
                len(body) < min_vox
                or z_top - z_bottom < config.min_person_height_m - 1e-9
                or z_top < config.min_person_top_m - 1e-9
            ):
                pieces.append(body)
                continue
            if z_top > config.max_person_top_m + 1e-9:
                continue
            bodies.append(body)
    if not bodies:
        return []
    bodies = _attach_below(bodies, pieces, grid)
    lower = np.concatenate(lowers)
    feet: list[NDArray[np.intp]] = [np.zeros((0, 3), dtype=np.intp) for _ in bodies]
    if len(lower):
        m = config.foot_margin_m / vs
        dist = np.full((len(lower), len(bodies)), np.inf)
        for b, body in enumerate(bodies):
            lo, hi = body[:, :2].min(axis=0) - m, body[:, :2].max(axis=0) + m
            inside_fp = np.all((lower[:, :2] >= lo) & (lower[:, :2] <= hi), axis=1)
            centre = body[:, :2].mean(axis=0)
            dist[inside_fp, b] = np.hypot(*(lower[inside_fp, :2] - centre).T)
        owner = dist.argmin(axis=1)
        has = np.isfinite(dist.min(axis=1))
        for b in range(len(bodies)):
            feet[b] = lower[has & (owner == b)]
    persons = [np.concatenate([body, feet[b]]) for b, body in enumerate(bodies)]
    keep = [b for b in range(len(bodies)) if _plausible(bodies[b], persons[b], grid, config)]
    found = []
    for body, ijk in _merge_close([bodies[b] for b in keep], [persons[b] for b in keep], grid, config):
        det = _describe(ijk, body, grid, config)
        found.append((det, ijk))
    found.sort(key=lambda t: (float(t[0].position[0]), float(t[0].position[1])))
    return [
        Person(
            detection=PersonDetection(
                id=pid, position=d.position, lower=d.lower, upper=d.upper, height_m=d.height_m, n_voxels=d.n_voxels
            ),
            voxels=ijk,
        )
        for pid, (d, ijk) in enumerate(found)
    ]
