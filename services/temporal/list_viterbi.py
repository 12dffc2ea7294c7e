"""The N best trajectories through a trellis that grows one frame at a time (List Viterbi, paper Eq. 9).

Each frame ``t`` brings ``M_t`` nodes (pose candidates: detections and predictions) with node
log-likelihoods ``log p(O_t | pi_t)`` and, from the previous frame's nodes, transition
log-probabilities ``log p(pi_t | pi_{t-1})``. A trajectory is one node per frame; its score is the
sum of its node and transition log-values (the log of Eq. 9). This module keeps the ``N`` best
trajectories, as the parallel List Viterbi algorithm of Seshadri & Sundberg (1994) does: every
node holds the ``N`` best partial paths that end there, as scores sorted best first and back
pointers (previous node, rank of the partial path there). A partial path among the ``N`` best
that end at node ``j`` extends one among the ``N`` best that end at its previous node, so merging
the previous frame's lists (each shifted by its transition to ``j``) and keeping the first ``N``
gives node ``j``'s list exactly; the ``N`` best trajectories are the ``N`` best entries over all
nodes of the last frame.

Sliding window (truncated traceback)
    The forward recursion runs over the whole sequence, so the scores are those of whole
    trajectories from the first frame. Back pointers are kept only for the last ``window`` frames
    pushed (empty frames count): :func:`best_paths` returns each trajectory's part in the window,
    and the part before the window is fixed (decided, never returned nor revised). So memory and
    the traceback are bounded, and the returned rows are the window's parts of the ``N`` best
    whole trajectories. Two trajectories that differ only before the window have the same window
    part: rows can repeat, with their own (different or tied) scores. The paper runs the Viterbi
    recursion "in a sliding window over the last 50 frames"; this is that window.

Ties
    Every ordering here is by score, best first, and among equal scores by (previous node, rank
    there) ascending at a node and by (node, rank) ascending over the last frame. By induction this
    orders tied trajectories by their node sequence read backwards (last frame's node first, then
    the one before, ...), lexicographically ascending, whatever the frame count (exact where the
    sums are exact; the tests use integer-valued scores).

Impossible nodes and transitions
    ``-inf`` node log-likelihoods and transitions are allowed and mean impossible: no partial path
    passes through them. A node's list then holds fewer than ``N`` paths (the rest of its row is
    ``-inf`` with back pointers ``-1``), and :func:`best_paths` returns only finite-score
    trajectories. If no trajectory is possible any more, none will be: the recursion is exact.
    NaN and ``+inf`` are refused.

Empty frames
    A frame with no node (``M = 0``) is recorded (its column in :func:`best_paths` is ``-1``); the
    current scores stay those of the last non-empty frame, and the next non-empty frame's
    transitions are from those nodes, ``(M_last_nonempty, M)``.

Cost and memory
    :func:`list_viterbi_step` merges, for each node, the previous frame's sorted lists with a binary
    heap: ``O(M_prev + N log M_prev)`` per node, ``M (M_prev + N log M_prev)`` per frame (compiled
    with numba; :func:`list_viterbi_step_reference` sorts all ``M_prev N`` candidates per node in
    numpy and is the tests' reference). Back pointers are two ``int16`` arrays ``(M_t, N)`` per
    window frame (``M_t`` and ``N`` at most 32767): 1 MB per frame at ``M = N = 500``, 50 MB for a
    window of 50. The state is immutable and states share their frames' (read-only) arrays, so a
    step copies nothing but the new frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

MAX_INDEX = int(np.iinfo(np.int16).max)
"""The most nodes per frame and the largest ``n_best``: back pointers are ``int16``."""

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.int16]

_NEG_INF = -math.inf


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class WindowState:
    """Everything the List Viterbi recursion needs to go on: the window's back pointers and current scores.

    Build it with :meth:`empty` or :func:`list_viterbi_step`; :meth:`to_arrays` and
    :meth:`from_arrays` checkpoint it. Its arrays are read-only and shared between states.

    Attributes
    ----------
    n_best : int
        ``N``: partial paths kept per node, and the most trajectories :func:`best_paths` returns.
    window : int
        ``W``: frames whose back pointers are kept (the last ``W`` pushed, empty ones included).
    frames : (L,) int64 array
        The window's frame indices, oldest first, strictly increasing; ``L <= W``.
    prev_node, prev_rank : tuple of L (M_f, N) int16 arrays
        Per window frame ``f`` and node ``j``: the back pointer of the ``r``-th best partial path
        ending at ``j``: the node of the previous non-empty frame and its rank there (``-1``: no
        such path, or the sequence's first non-empty frame). ``M_f = 0`` for an empty frame.
    scores : (M_last, N) float64 array
        Log-scores of the ``N`` best partial paths ending at each node of the last non-empty frame
        pushed, best first per row, ``-inf`` where fewer exist; ``(0, N)`` before any node.
    scores_frame : int
        The frame ``scores`` belongs to (the last non-empty frame pushed), ``-1`` before any node.
    """

    n_best: int
    window: int
    frames: NDArray[np.int64]
    prev_node: tuple[IndexArray, ...]
    prev_rank: tuple[IndexArray, ...]
    scores: FloatArray
    scores_frame: int

    def __post_init__(self) -> None:
        _check_settings(self.n_best, self.window)
        n, length = self.n_best, len(self.frames)
        if self.frames.ndim != 1 or length > self.window:
            raise ValueError(f"frames must be (L,) with L <= window {self.window}, got shape {self.frames.shape}")
        if length > 1 and not bool(np.all(np.diff(self.frames) > 0)):
            raise ValueError("frames must be strictly increasing")
        if len(self.prev_node) != length or len(self.prev_rank) != length:
            raise ValueError(
                f"prev_node and prev_rank need one array per window frame ({length}), "
                f"got {len(self.prev_node)} and {len(self.prev_rank)}"
            )
        for a, b in zip(self.prev_node, self.prev_rank, strict=True):
            if a.ndim != 2 or a.shape[1] != n or b.shape != a.shape:
                raise ValueError(f"back pointers must be (M, {n}) pairs, got {a.shape} and {b.shape}")
        if self.scores.ndim != 2 or self.scores.shape[1] != n:
            raise ValueError(f"scores must be (M, {n}), got {self.scores.shape}")
        if (self.scores_frame < 0) != (self.scores.shape[0] == 0):
            raise ValueError("scores_frame must be -1 exactly when there are no scores yet")

    @classmethod
    def empty(cls, n_best: int = 500, window: int = 50) -> WindowState:
        """The state before the first frame."""
        _check_settings(n_best, window)
        return cls(
            n_best=n_best,
            window=window,
            frames=_frozen(np.zeros(0, dtype=np.int64)),
            prev_node=(),
            prev_rank=(),
            scores=_frozen(np.full((0, n_best), _NEG_INF)),
            scores_frame=-1,
        )

    @property
    def sizes(self) -> NDArray[np.int64]:
        """``(L,)``: nodes per window frame (0 for an empty frame)."""
        return np.array([a.shape[0] for a in self.prev_node], dtype=np.int64)

    @property
    def last_frame(self) -> int | None:
        """The last frame pushed, None before any."""
        return int(self.frames[-1]) if len(self.frames) else None

    @property
    def n_paths(self) -> int:
        """How many trajectories :func:`best_paths` returns at most: finite-score ones, at most ``N``."""
        return min(self.n_best, int(np.count_nonzero(self.scores > _NEG_INF)))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The state as named arrays (for ``numpy.savez``); :meth:`from_arrays` reads them back.

        Keys: ``n_best``, ``window``, ``scores_frame`` (0-d int64), ``frames`` (L,), ``sizes`` (L,)
        int64, ``prev_node`` and ``prev_rank`` (sum of sizes, N) int16 (the window frames' arrays
        stacked, oldest first), ``scores`` (M_last, N) float64.
        """
        n = self.n_best
        return {
            "n_best": np.array(n, dtype=np.int64),
            "window": np.array(self.window, dtype=np.int64),
            "scores_frame": np.array(self.scores_frame, dtype=np.int64),
            "frames": np.array(self.frames, dtype=np.int64),
            "sizes": self.sizes,
            "prev_node": np.concatenate([np.zeros((0, n), np.int16), *self.prev_node]),
            "prev_rank": np.concatenate([np.zeros((0, n), np.int16), *self.prev_rank]),
            "scores": np.array(self.scores, dtype=np.float64),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, ArrayLike]) -> WindowState:
        """The state that :meth:`to_arrays` wrote (a dict or an open ``.npz``); extra keys are ignored."""
        keys = ("n_best", "window", "scores_frame", "frames", "sizes", "prev_node", "prev_rank", "scores")
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise ValueError(f"a List Viterbi state needs the arrays {', '.join(keys)}; missing {', '.join(missing)}")
        a = {k: np.asarray(arrays[k]) for k in keys}
        for k in ("n_best", "window", "scores_frame"):
            if a[k].shape != () or a[k].dtype.kind not in "iu":
                raise ValueError(f"{k} must be a 0-d integer array, got {a[k].dtype} with shape {a[k].shape}")
        n = int(a["n_best"])
        _check_settings(n, int(a["window"]))
        sizes = a["sizes"]
        if sizes.ndim != 1 or sizes.shape != a["frames"].shape or (sizes.size and sizes.min() < 0):
            raise ValueError(f"sizes must be (L,) non-negative like frames {a['frames'].shape}, got {sizes.shape}")
        total = int(sizes.sum())
        for k in ("prev_node", "prev_rank"):
            if a[k].shape != (total, n) or a[k].dtype.kind not in "iu":
                raise ValueError(f"{k} must be ({total}, {n}) integers, got {a[k].dtype} with shape {a[k].shape}")
            if a[k].size and (a[k].min() < -1 or a[k].max() > MAX_INDEX):
                raise ValueError(f"{k} must hold indices from -1 to {MAX_INDEX}")
        cuts = np.cumsum(sizes)[:-1]
        node = np.split(a["prev_node"].astype(np.int16), cuts) if len(sizes) else []
        rank = np.split(a["prev_rank"].astype(np.int16), cuts) if len(sizes) else []
        scores = np.array(a["scores"], dtype=np.float64)
        if scores.ndim == 2 and not bool(np.all(scores < math.inf)):
            raise ValueError("scores must be finite or -inf")
        return cls(
            n_best=n,
            window=int(a["window"]),
            frames=_frozen(np.array(a["frames"], dtype=np.int64)),
            prev_node=tuple(_frozen(np.ascontiguousarray(x)) for x in node),
            prev_rank=tuple(_frozen(np.ascontiguousarray(x)) for x in rank),
            scores=_frozen(scores),
            scores_frame=int(a["scores_frame"]),
        )


def _check_settings(n_best: int, window: int) -> None:
    if isinstance(n_best, bool) or not isinstance(n_best, int | np.integer) or not 1 <= n_best <= MAX_INDEX:
        raise ValueError(f"n_best must be an integer from 1 to {MAX_INDEX}, got {n_best!r}")
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window must be a positive integer (frames), got {window!r}")


# --- the compiled merge ------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, inline="always")
def _better(va: float, ia: int, vb: float, ib: int) -> bool:
    """Heap order: higher score first, then lower list index (one entry per list is in the heap)."""
    return va > vb or (va == vb and ia < ib)


@numba.njit(cache=True, nogil=True)
def _sift_down(hv: FloatArray, hi: NDArray[np.int32], pos: int, size: int) -> None:
    v = hv[pos]
    i = hi[pos]
    while True:
        c = 2 * pos + 1
        if c >= size:
            break
        cv = hv[c]
        ci = hi[c]
        if c + 1 < size:
            dv = hv[c + 1]
            di = hi[c + 1]
            if _better(dv, di, cv, ci):
                c += 1
                cv = dv
                ci = di
        if not _better(cv, ci, v, i):
            break
        hv[pos] = cv
        hi[pos] = ci
        pos = c
    hv[pos] = v
    hi[pos] = i


@numba.njit(cache=True, nogil=True)
def _merge(
    prev: FloatArray,
    tj: FloatArray,
    add: float,
    k: int,
    out_s: FloatArray,
    out_n: IndexArray,
    out_r: IndexArray,
    hv: FloatArray,
    hi: NDArray[np.int32],
    cur: NDArray[np.int32],
) -> int:
    """The ``k`` best of ``(prev[i, r] + tj[i]) + add`` over all ``i, r``, by (score desc, i, r).

    Each row of ``prev`` is sorted descending with its ``-inf`` entries last, so the rows are
    sorted lists that a binary heap with one entry per row merges (``hv``, ``hi``: the heap's
    scores and rows; ``cur``: each row's rank in the heap, zero on entry and on return).
    Writes ``out_*[:n]``, returns ``n``.
    """
    m_prev, n_cols = prev.shape
    size = 0
    for i in range(m_prev):
        v = (prev[i, 0] + tj[i]) + add
        if v > -np.inf:
            hv[size] = v
            hi[size] = i
            size += 1
    for pos in range(size // 2 - 1, -1, -1):
        _sift_down(hv, hi, pos, size)
    n = 0
    while n < k and size > 0:
        i = hi[0]
        r = cur[i]
        out_s[n] = hv[0]
        out_n[n] = i
        out_r[n] = r
        n += 1
        r += 1
        nxt = -np.inf
        if r < n_cols:
            nxt = (prev[i, r] + tj[i]) + add
        if nxt > -np.inf:
            hv[0] = nxt
            cur[i] = r
        else:
            size -= 1
            hv[0] = hv[size]
            hi[0] = hi[size]
        _sift_down(hv, hi, 0, size)
    for q in range(n):
        cur[out_n[q]] = 0
    return n


@numba.njit(cache=True, nogil=True)
def _extend_kernel(
    prev: FloatArray, trans: FloatArray, ll: FloatArray, out_s: FloatArray, out_n: IndexArray, out_r: IndexArray
) -> None:
    m_prev, n_best = prev.shape
    columns = np.ascontiguousarray(trans.T)  # each node's transitions contiguous
    hv = np.empty(m_prev, dtype=np.float64)
    hi = np.empty(m_prev, dtype=np.int32)
    cur = np.zeros(m_prev, dtype=np.int32)
    for j in range(ll.shape[0]):
        if ll[j] > -np.inf:
            _merge(prev, columns[j], ll[j], n_best, out_s[j], out_n[j], out_r[j], hv, hi, cur)


@numba.njit(cache=True, nogil=True)
def _top_kernel(scores: FloatArray, k: int, out_s: FloatArray, out_n: IndexArray, out_r: IndexArray) -> int:
    m = scores.shape[0]
    hv = np.empty(m, dtype=np.float64)
    hi = np.empty(m, dtype=np.int32)
    cur = np.zeros(m, dtype=np.int32)
    return _merge(scores, np.zeros(m), 0.0, k, out_s, out_n, out_r, hv, hi, cur)


def _blank(m: int, n: int) -> tuple[FloatArray, IndexArray, IndexArray]:
    return np.full((m, n), _NEG_INF), np.full((m, n), -1, dtype=np.int16), np.full((m, n), -1, dtype=np.int16)


def _extend_numba(prev: FloatArray, trans: FloatArray, ll: FloatArray) -> tuple[FloatArray, IndexArray, IndexArray]:
    s, node, rank = _blank(ll.shape[0], prev.shape[1])
    _extend_kernel(prev, trans, ll, s, node, rank)
    return s, node, rank


def _extend_reference(prev: FloatArray, trans: FloatArray, ll: FloatArray) -> tuple[FloatArray, IndexArray, IndexArray]:
    """All ``M_prev N`` candidates of each node, sorted (stable, so ties go by flat index = (i, r))."""
    n_best = prev.shape[1]
    s, node, rank = _blank(ll.shape[0], n_best)
    for j in range(ll.shape[0]):
        if not ll[j] > _NEG_INF:
            continue
        flat = ((prev + trans[:, j][:, None]) + ll[j]).ravel()
        order = np.argsort(-flat, kind="stable")[:n_best]
        keep = order[flat[order] > _NEG_INF]
        s[j, : len(keep)] = flat[keep]
        node[j, : len(keep)] = keep // n_best
        rank[j, : len(keep)] = keep % n_best
    return s, node, rank


# --- the public step -----------------------------------------------------------------------------

_Extend = Callable[[FloatArray, FloatArray, FloatArray], tuple[FloatArray, IndexArray, IndexArray]]


def _no_nan_or_plus_inf(a: FloatArray, name: str) -> None:
    if not bool(np.all(a < math.inf)):
        raise ValueError(f"{name} must hold finite log-values or -inf (impossible), got NaN or +inf")


def _step(
    state: WindowState | None,
    node_log_lik: ArrayLike,
    trans_log: ArrayLike | None,
    frame: int,
    n_best: int,
    window: int,
    extend: _Extend,
) -> WindowState:
    _check_settings(n_best, window)
    if state is None:
        state = WindowState.empty(n_best, window)
    elif state.n_best != n_best or state.window != window:
        raise ValueError(
            f"the state was made with n_best={state.n_best}, window={state.window}; "
            f"got n_best={n_best}, window={window}"
        )
    if isinstance(frame, bool) or not isinstance(frame, int | np.integer):
        raise ValueError(f"frame must be an integer, got {frame!r}")
    last = state.last_frame
    if last is not None and frame <= last:
        raise ValueError(f"frames must be pushed in increasing order: frame {frame} after frame {last}")
    ll = np.ascontiguousarray(node_log_lik, dtype=np.float64)
    if ll.ndim != 1:
        raise ValueError(f"node_log_lik must be (M,), got shape {ll.shape}")
    m = ll.shape[0]
    if m > MAX_INDEX:
        raise ValueError(f"at most {MAX_INDEX} nodes per frame, got {m}")
    _no_nan_or_plus_inf(ll, "node_log_lik")
    m_prev = state.scores.shape[0]
    trans: FloatArray | None = None
    if trans_log is not None:
        trans = np.ascontiguousarray(trans_log, dtype=np.float64)
        if trans.shape != (m_prev, m):
            raise ValueError(
                f"trans_log must be (M_prev, M) = ({m_prev}, {m}): from the last non-empty frame's "
                f"{m_prev} nodes to this frame's {m}, got shape {trans.shape}"
            )
        _no_nan_or_plus_inf(trans, "trans_log")
    elif m_prev > 0 and m > 0:
        raise ValueError(
            f"trans_log is needed after frame {state.scores_frame} ({m_prev} nodes): ({m_prev}, {m}), got None"
        )
    n = state.n_best
    if m == 0:
        scores, scores_frame = state.scores, state.scores_frame
        node, rank = np.zeros((0, n), np.int16), np.zeros((0, n), np.int16)
    elif trans is None or m_prev == 0:
        scores, node, rank = _blank(m, n)
        scores[:, 0] = ll
        scores_frame = int(frame)
    else:
        scores, node, rank = extend(np.ascontiguousarray(state.scores), trans, ll)
        scores_frame = int(frame)
    keep = min(len(state.frames), state.window - 1)
    start = len(state.frames) - keep
    return WindowState(
        n_best=n,
        window=state.window,
        frames=_frozen(np.append(state.frames[start:], np.int64(frame))),
        prev_node=(*state.prev_node[start:], _frozen(node)),
        prev_rank=(*state.prev_rank[start:], _frozen(rank)),
        scores=scores if scores is state.scores else _frozen(scores),
        scores_frame=scores_frame,
    )


def list_viterbi_step(
    state: WindowState | None,
    node_log_lik: ArrayLike,
    trans_log: ArrayLike | None,
    frame: int,
    n_best: int,
    window: int,
) -> WindowState:
    """One frame of the List Viterbi recursion: the state after pushing ``frame``'s nodes.

    Parameters
    ----------
    state : WindowState or None
        The state after the previous frame; None (or :meth:`WindowState.empty`) before the first.
    node_log_lik : (M,) float array
        Log-likelihood of each node of this frame (Eq. 3's observation likelihood), ``-inf`` for
        impossible; ``M = 0`` records an empty frame.
    trans_log : (M_prev, M) float array or None
        Transition log-probabilities from the last non-empty frame's ``M_prev`` nodes to this
        frame's, ``-inf`` for impossible. None only while no earlier frame had a node (or for an
        empty frame).
    frame : int
        This frame's index, above the previous frame's.
    n_best : int
        ``N``, partial paths kept per node (1 to :data:`MAX_INDEX`); must equal the state's.
    window : int
        ``W``, frames of back pointers kept; must equal the state's.

    Returns
    -------
    WindowState
        A new state; ``state`` is unchanged (they share the older frames' read-only arrays).

    Raises
    ------
    ValueError
        On a shape that does not fit the state, NaN or ``+inf`` values, a frame not after the last,
        or settings that differ from the state's.
    """
    return _step(state, node_log_lik, trans_log, frame, n_best, window, _extend_numba)


def list_viterbi_step_reference(
    state: WindowState | None,
    node_log_lik: ArrayLike,
    trans_log: ArrayLike | None,
    frame: int,
    n_best: int,
    window: int,
) -> WindowState:
    """:func:`list_viterbi_step` sorting every candidate in numpy (slow: ``M M_prev N log``; for tests)."""
    return _step(state, node_log_lik, trans_log, frame, n_best, window, _extend_reference)


# --- traceback -----------------------------------------------------------------------------------


def _check_k(state: WindowState, k: int | None) -> int:
    if k is None:
        return state.n_best
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= state.n_best:
        raise ValueError(f"k must be an integer from 1 to n_best={state.n_best}, got {k!r}")
    return int(k)


def _trace(
    state: WindowState, node: NDArray[np.int64], rank: NDArray[np.int64], scores: FloatArray
) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64]]:
    length = len(state.frames)
    paths = np.full((len(node), length), -1, dtype=np.int64)
    for f in range(length - 1, -1, -1):
        pn, pr = state.prev_node[f], state.prev_rank[f]
        if pn.shape[0] == 0:
            continue
        paths[:, f] = node
        node, rank = pn[node, rank].astype(np.int64), pr[node, rank].astype(np.int64)
    return paths, scores, np.array(state.frames, dtype=np.int64)


def best_paths(state: WindowState, k: int | None = None) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64]]:
    """The ``K`` best trajectories ending at the last frame, best first, over the window's frames.

    Parameters
    ----------
    state : WindowState
    k : int, optional
        How many (1 to ``n_best``; default ``n_best``). Fewer come back where fewer trajectories
        have a finite score (:attr:`WindowState.n_paths`).

    Returns
    -------
    paths : (K, L) int64 array
        Node index per window frame (``-1`` for an empty frame; before a sequence's first node
        frame too). The part before the window is not returned (module docstring), so rows can repeat.
    scores : (K,) float64 array
        Log-scores of the whole trajectories (from the first frame), descending; ties are ordered as
        the module docstring says.
    frames : (L,) int64 array
        The window's frame indices, oldest first.
    """
    kk = _check_k(state, k)
    m = state.scores.shape[0]
    out_s = np.full(kk, _NEG_INF)
    out_n = np.full(kk, -1, dtype=np.int16)
    out_r = np.full(kk, -1, dtype=np.int16)
    got = _top_kernel(np.ascontiguousarray(state.scores), kk, out_s, out_n, out_r) if m else 0
    node, rank = out_n[:got].astype(np.int64), out_r[:got].astype(np.int64)
    return _trace(state, node, rank, state.scores[node, rank].copy())


def best_paths_reference(
    state: WindowState, k: int | None = None
) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64]]:
    """:func:`best_paths` with a numpy sort of all ``M N`` final scores (for tests)."""
    kk = _check_k(state, k)
    flat = state.scores.ravel()
    order = np.argsort(-flat, kind="stable")[:kk]
    keep = order[flat[order] > _NEG_INF]
    node, rank = keep // state.n_best, keep % state.n_best
    return _trace(state, node.astype(np.int64), rank.astype(np.int64), flat[keep].copy())


class ListViterbi:
    """The List Viterbi recursion as an object: :func:`list_viterbi_step` and :func:`best_paths` over a held state.

    Parameters
    ----------
    n_best : int
        ``N``, trajectories kept (the paper: 500).
    window : int
        ``W``, frames of back pointers kept (the paper: 50).
    state : WindowState, optional
        A state to resume from (:meth:`WindowState.from_arrays`); its ``n_best`` and ``window``
        must equal the ones given.

    Attributes
    ----------
    state : WindowState
        The state after the frames pushed so far.
    """

    def __init__(self, n_best: int = 500, window: int = 50, state: WindowState | None = None) -> None:
        _check_settings(n_best, window)
        if state is not None and (state.n_best != n_best or state.window != window):
            raise ValueError(
                f"the state was made with n_best={state.n_best}, window={state.window}; "
                f"got n_best={n_best}, window={window}"
            )
        self.n_best = n_best
        self.window = window
        self.state: WindowState = state if state is not None else WindowState.empty(n_best, window)

    def push(self, node_log_lik: ArrayLike, trans_log: ArrayLike | None, frame: int) -> None:
        """Add a frame (:func:`list_viterbi_step`)."""
        self.state = list_viterbi_step(self.state, node_log_lik, trans_log, frame, self.n_best, self.window)

    def best(self, k: int | None = None) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64]]:
        """The ``K`` best trajectories over the window (:func:`best_paths`)."""
        return best_paths(self.state, k)
