"""Volume carving of per-camera foreground masks, tolerant of a camera's bad mask.

Each voxel gets a uint16 of votes: bit ``c`` is set where camera ``c`` sees the voxel and its
mask is foreground there (``VoxelLookup.seen`` has the bits of the cameras that see it at all).

Carving is k-of-n at two levels:

* per voxel: a voxel is occupied when at least ``carve_min_votes`` of the cameras in use call it
  foreground and at most ``voxel_max_misses`` of those that see it call it background;
* per frame: a camera whose mask disagrees with what the other cameras carve (the fraction of
  their voxels it sees as foreground, its *agreement*, is below ``camera_agreement_min``) is left
  out, at most ``max_excluded_cameras`` of them, the least agreeing first. A camera whose mask is
  empty has agreement 0; ghosts of two people seen by two cameras lower the agreement of a good
  third camera far less. Leaving the camera out rather than allowing a miss in every voxel keeps
  the carving strict, so that two cameras alone do not make ghost people. A camera that confirms
  at least ``camera_keep_confirmed_m3`` of the others' carving in absolute terms is kept whatever
  its agreement: where the clutter of two cameras crosses in a large phantom, the third, good
  camera's agreement drops below the threshold although it confirms the whole person, and
  leaving it out would hand the frame to the two cameras that carve the phantom.

:func:`carve` works coarse to fine: blocks of ``carve_block``:sup:`3` voxels are first tested
against integral images of the masks (:func:`candidate_blocks`), and only the voxels of blocks that
may be occupied are looked up, a small fraction of the grid for a few people. The loops are
compiled with numba; :func:`carve_reference` applies the same rules to the whole grid in plain
numpy, and the tests check that both agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import VoxelLookup

Bits = NDArray[np.uint16]

POPCOUNT: NDArray[np.uint8] = np.array([bin(i).count("1") for i in range(1 << 16)], dtype=np.uint8)
POPCOUNT.setflags(write=False)


def stack_masks(lookup: VoxelLookup, masks: Sequence[NDArray[np.bool_]]) -> NDArray[np.uint8]:
    """Concatenate the flattened masks (processing resolution, rig order) as ``VoxelLookup.pixel`` indexes them."""
    if len(masks) != lookup.n_cameras:
        raise ValueError(f"need one mask per camera ({lookup.n_cameras}), got {len(masks)}")
    flat = np.empty(int(lookup.offsets[-1]), dtype=np.uint8)
    for c, m in enumerate(masks):
        if m.shape != lookup.shapes[c]:
            raise ValueError(
                f"mask of camera {lookup.cameras[c]!r} has shape {m.shape}, expected {lookup.shapes[c]} "
                "(the camera's image at bgs_scale)"
            )
        flat[lookup.offsets[c] : lookup.offsets[c + 1]] = np.asarray(m, dtype=bool).ravel()
    return flat


@numba.njit(cache=True, nogil=True)
def _candidate_blocks(
    rects: NDArray[np.int32],
    block_seen: Bits,
    integral: NDArray[np.int32],
    integral_offsets: NDArray[np.int64],
    integral_widths: NDArray[np.int64],
    usable: int,
    min_votes: int,
    max_misses: int,
    popcount: NDArray[np.uint8],
    out: NDArray[np.int64],
) -> int:
    n_cam, n_blocks = rects.shape[0], rects.shape[1]
    n = 0
    for blk in range(n_blocks):
        fg = 0
        miss = 0
        for c in range(n_cam):
            if not usable & (1 << c):
                continue
            r0, c0, r1, c1 = rects[c, blk, 0], rects[c, blk, 1], rects[c, blk, 2], rects[c, blk, 3]
            if r1 < r0:
                continue
            w = integral_widths[c]
            o = integral_offsets[c]
            total = (
                integral[o + (r1 + 1) * w + c1 + 1]
                - integral[o + r0 * w + c1 + 1]
                - integral[o + (r1 + 1) * w + c0]
                + integral[o + r0 * w + c0]
            )
            if total > 0:
                fg |= 1 << c
            elif block_seen[blk] & (1 << c):
                miss |= 1 << c
        if popcount[fg] >= min_votes and popcount[miss] <= max_misses + 1:
            out[n] = blk
            n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _votes_and_agreement_blocks(
    pixel: NDArray[np.int32],
    flat: NDArray[np.uint8],
    seen: Bits,
    blocks: NDArray[np.int64],
    shape: tuple[int, int, int],
    b: int,
    usable: int,
    min_votes: int,
    max_misses: int,
    popcount: NDArray[np.uint8],
    votes: Bits,
    support: NDArray[np.int64],
    agree: NDArray[np.int64],
) -> None:
    nx, ny, nz = shape
    by, bz = -(-ny // b), -(-nz // b)
    n_cam = pixel.shape[0]
    for t in range(blocks.shape[0]):
        blk = blocks[t]
        bi = blk // (by * bz)
        bj = (blk // bz) % by
        bk = blk % bz
        for i in range(bi * b, min(nx, bi * b + b)):
            for j in range(bj * b, min(ny, bj * b + b)):
                base = (i * ny + j) * nz
                for k in range(bk * b, min(nz, bk * b + b)):
                    v = base + k
                    bits = 0
                    for c in range(n_cam):
                        p = pixel[c, v]
                        if p >= 0 and flat[p]:
                            bits |= 1 << c
                    votes[v] = bits
                    s = seen[v] & usable
                    if popcount[bits & s] < min_votes:
                        continue
                    for c in range(n_cam):
                        bit = 1 << c
                        if not s & bit:
                            continue
                        others = s & ~bit
                        if popcount[bits & others] >= min_votes and popcount[others & ~bits] <= max_misses:
                            support[c] += 1
                            if bits & bit:
                                agree[c] += 1


@numba.njit(cache=True, nogil=True)
def _occupancy_blocks(
    votes: Bits,
    seen: Bits,
    blocks: NDArray[np.int64],
    shape: tuple[int, int, int],
    b: int,
    used: int,
    min_votes: int,
    max_misses: int,
    popcount: NDArray[np.uint8],
    out: NDArray[np.bool_],
    indices: NDArray[np.int64],
) -> int:
    nx, ny, nz = shape
    by, bz = -(-ny // b), -(-nz // b)
    n = 0
    for t in range(blocks.shape[0]):
        blk = blocks[t]
        bi = blk // (by * bz)
        bj = (blk // bz) % by
        bk = blk % bz
        for i in range(bi * b, min(nx, bi * b + b)):
            for j in range(bj * b, min(ny, bj * b + b)):
                base = (i * ny + j) * nz
                for k in range(bk * b, min(nz, bk * b + b)):
                    v = base + k
                    s = seen[v] & used
                    bv = votes[v] & s
                    occ = popcount[bv] >= min_votes and popcount[s & ~bv] <= max_misses
                    out[v] = occ
                    if occ:
                        indices[n] = v
                        n += 1
    return n


def candidate_blocks(
    lookup: VoxelLookup, masks: Sequence[NDArray[np.bool_]], usable: int, config: PreprocessConfig
) -> NDArray[np.int64]:
    """Blocks that may hold voxels of the carving or of a camera's leave-one-out carving (coarse test).

    A camera votes for a block when any pixel of the block's rectangle is foreground (integral
    image) and misses it when none is and it sees the whole block. Since a voxel's pixel lies in its
    block's rectangle, a block without ``carve_min_votes`` votes, or with more than
    ``voxel_max_misses + 1`` misses, holds no voxel that :func:`votes_and_agreement_reference` counts.

    Returns
    -------
    (K,) int64 array
        Flat block indices (C order of :attr:`VoxelLookup.block_shape`), increasing.
    """
    integrals = [cv2.integral(np.ascontiguousarray(m, dtype=np.uint8)) for m in masks]
    widths = np.array([i.shape[1] for i in integrals], dtype=np.int64)
    offs = np.zeros(len(integrals) + 1, dtype=np.int64)
    offs[1:] = np.cumsum([i.size for i in integrals])
    flat = np.concatenate([i.ravel() for i in integrals]).astype(np.int32)
    out = np.empty(lookup.block_seen.shape[0], dtype=np.int64)
    n = _candidate_blocks(
        lookup.block_rects,
        lookup.block_seen,
        flat,
        offs,
        widths,
        int(usable),
        config.carve_min_votes,
        config.voxel_max_misses,
        POPCOUNT,
        out,
    )
    return out[:n].copy()


def votes_and_agreement_reference(
    lookup: VoxelLookup, flat: NDArray[np.uint8], usable: int, min_votes: int, max_misses: int
) -> tuple[Bits, NDArray[np.int64], NDArray[np.int64]]:
    """Vote bits of every voxel, and each camera's support and agreement (plain numpy, the whole grid).

    Parameters
    ----------
    lookup : VoxelLookup
    flat : (P,) uint8 array
        The masks, from :func:`stack_masks`.
    usable : int
        Bit mask of the cameras whose masks count.
    min_votes, max_misses : int
        The per-voxel rule (see the module docstring).

    Returns
    -------
    votes : (N,) uint16 array
    support : (C,) int64 array
        Per camera ``c``: voxels it sees that the other usable cameras carve as occupied.
    agree : (C,) int64 array
        Those of them camera ``c`` sees as foreground.
    """
    n_cam, n = lookup.pixel.shape
    votes = np.zeros(n, dtype=np.uint16)
    for c in range(n_cam):
        p = lookup.pixel[c]
        fg = np.zeros(n, dtype=bool)
        ok = p >= 0
        fg[ok] = flat[p[ok]] > 0
        votes[fg] |= np.uint16(1 << c)
    s = lookup.seen & np.uint16(usable)
    support = np.zeros(n_cam, dtype=np.int64)
    agree = np.zeros(n_cam, dtype=np.int64)
    for c in range(n_cam):
        bit = np.uint16(1 << c)
        others = s & ~bit
        carved = (POPCOUNT[votes & others] >= min_votes) & (POPCOUNT[others & ~votes] <= max_misses) & ((s & bit) > 0)
        support[c] = int(carved.sum())
        agree[c] = int((carved & ((votes & bit) > 0)).sum())
    return votes, support, agree


def occupancy_reference(
    lookup: VoxelLookup, votes: Bits, used: int, min_votes: int, max_misses: int
) -> NDArray[np.bool_]:
    """(N,) bool: occupied voxels when only the cameras in the bit mask ``used`` count (plain numpy)."""
    s = lookup.seen & np.uint16(used)
    b = votes & s
    out: NDArray[np.bool_] = (POPCOUNT[b] >= min_votes) & (POPCOUNT[s & ~b] <= max_misses)
    return out


def select_cameras(
    support: NDArray[np.int64], agree: NDArray[np.int64], usable: int, config: PreprocessConfig
) -> tuple[int, NDArray[np.float64]]:
    """Leave out up to ``max_excluded_cameras`` usable cameras whose agreement is below ``camera_agreement_min``.

    A camera that confirms at least :attr:`PreprocessConfig.camera_keep_voxels` voxels (``agree``)
    is kept whatever its agreement (module docstring).

    Returns
    -------
    used : int
        Bit mask of the cameras to carve with.
    agreement : (C,) float array
        ``agree / support`` per camera; NaN where the other cameras carve nothing it sees (no
        evidence against it), or where the camera is not usable.
    """
    n_cam = support.shape[0]
    agreement = np.full(n_cam, np.nan)
    for c in range(n_cam):
        if usable & (1 << c) and support[c] > 0:
            agreement[c] = agree[c] / support[c]
    keep = config.camera_keep_voxels
    bad = [
        c
        for c in range(n_cam)
        if np.isfinite(agreement[c]) and agreement[c] < config.camera_agreement_min and not (keep and agree[c] >= keep)
    ]
    bad.sort(key=lambda c: (agreement[c], c))
    used = usable
    for c in bad[: config.max_excluded_cameras]:
        used &= ~(1 << c)
    return used, agreement


@dataclass(frozen=True, eq=False)
class Carving:
    """The carving of one frame.

    Attributes
    ----------
    occupied : (N,) bool array
        In the grid's flat order.
    votes : (N,) uint16 array
        :func:`carve` fills them only in its candidate blocks (0 elsewhere, where no voxel can be occupied).
    used : int
        Bit mask of the cameras the carving used.
    usable : int
        Bit mask of the cameras whose masks were not failed (foreground fraction at most
        ``max_foreground_fraction``).
    agreement : (C,) float array
        See :func:`select_cameras`.
    indices : (K,) int64 array
        Flat indices of the occupied voxels, increasing.
    """

    occupied: NDArray[np.bool_]
    votes: Bits
    used: int
    usable: int
    agreement: NDArray[np.float64]
    indices: NDArray[np.int64]


def carve(
    lookup: VoxelLookup, masks: Sequence[NDArray[np.bool_]], config: PreprocessConfig, usable: int | None = None
) -> Carving:
    """Carve the grid from one frame's masks, coarse to fine (blocks first, then their voxels).

    Parameters
    ----------
    lookup : VoxelLookup
    masks : sequence of (h, w) bool arrays
        One per camera in rig order, at processing resolution.
    config : PreprocessConfig
    usable : int, optional
        Bit mask of the cameras whose masks count (default: all).

    Returns
    -------
    Carving
        The same occupancy, cameras and agreement as :func:`carve_reference` (the tests check it).
    """
    all_bits = (1 << lookup.n_cameras) - 1
    usable = all_bits if usable is None else int(usable) & all_bits
    flat = stack_masks(lookup, masks)
    blocks = candidate_blocks(lookup, masks, usable, config)
    n = lookup.grid.size
    votes = np.zeros(n, dtype=np.uint16)
    support = np.zeros(lookup.n_cameras, dtype=np.int64)
    agree = np.zeros(lookup.n_cameras, dtype=np.int64)
    shape = lookup.grid.shape
    mv, mm = config.carve_min_votes, config.voxel_max_misses
    _votes_and_agreement_blocks(
        lookup.pixel, flat, lookup.seen, blocks, shape, lookup.block, usable, mv, mm, POPCOUNT, votes, support, agree
    )
    used, agreement = select_cameras(support, agree, usable, config)
    occ = np.zeros(n, dtype=bool)
    idx = np.empty(blocks.shape[0] * lookup.block**3, dtype=np.int64)
    k = _occupancy_blocks(votes, lookup.seen, blocks, shape, lookup.block, used, mv, mm, POPCOUNT, occ, idx)
    return Carving(occupied=occ, votes=votes, used=used, usable=usable, agreement=agreement, indices=np.sort(idx[:k]))


def carve_reference(
    lookup: VoxelLookup, masks: Sequence[NDArray[np.bool_]], config: PreprocessConfig, usable: int | None = None
) -> Carving:
    """:func:`carve` on the whole grid, voxel by voxel, in plain numpy (for the tests)."""
    all_bits = (1 << lookup.n_cameras) - 1
    usable = all_bits if usable is None else int(usable) & all_bits
    flat = stack_masks(lookup, masks)
    mv, mm = config.carve_min_votes, config.voxel_max_misses
    votes, support, agree = votes_and_agreement_reference(lookup, flat, usable, mv, mm)
    used, agreement = select_cameras(support, agree, usable, config)
    occ = occupancy_reference(lookup, votes, used, mv, mm)
    return Carving(
        occupied=occ, votes=votes, used=used, usable=usable, agreement=agreement, indices=np.flatnonzero(occ)
    )
