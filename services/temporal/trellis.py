"""One person's trellis over time: the hypotheses of each frame as nodes, the List Viterbi over them.

A track's :class:`TrackWindow` holds, for each frame of the List Viterbi's window, the nodes of that
frame (verified detections and, with the ``-pred`` configurations, verified predictions) and the
List Viterbi's state (:mod:`services.temporal.list_viterbi`). :func:`extend` adds a frame: the
transition log-probabilities between the last non-empty frame's nodes and the new ones come from
the motion model (Eq. 10), weighted and floored as :class:`~services.temporal.config.TemporalConfig`
says; the node log-likelihoods are the verification's (Eq. 2). :func:`best_nodes` reads the best
trajectory back over the window.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.temporal.config import TemporalConfig
from services.temporal.list_viterbi import WindowState, best_paths, list_viterbi_step
from services.temporal.motion import HEAD, LEFT_ARM, RIGHT_ARM, TORSO, Gaussian, MotionModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class Nodes:
    """The trellis nodes of one person in one frame.

    Attributes
    ----------
    poses : (M, 13) float array, radians
    roots : (M, 3) float array, metres, world frame
    log_likelihood : (M,) float array
        Verification's ``log p(O | pi)``.
    predicted : (M,) bool array
        True for a prediction (Eq. 11), False for a detection.
    """

    poses: FloatArray
    roots: FloatArray
    log_likelihood: FloatArray
    predicted: BoolArray

    def __post_init__(self) -> None:
        m = self.poses.shape[0]
        if self.poses.shape != (m, 13) or self.roots.shape != (m, 3):
            raise ValueError(
                f"nodes need poses (M, 13) and roots (M, 3), got {self.poses.shape} and {self.roots.shape}"
            )
        if self.log_likelihood.shape != (m,) or self.predicted.shape != (m,):
            raise ValueError(
                f"nodes need log_likelihood and predicted of shape ({m},), got "
                f"{self.log_likelihood.shape} and {self.predicted.shape}"
            )

    @classmethod
    def empty(cls) -> Nodes:
        return cls(np.zeros((0, 13)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=bool))

    @classmethod
    def join(cls, a: Nodes, b: Nodes) -> Nodes:
        """``a``'s nodes, then ``b``'s."""
        return cls(
            np.concatenate([a.poses, b.poses]),
            np.concatenate([a.roots, b.roots]),
            np.concatenate([a.log_likelihood, b.log_likelihood]),
            np.concatenate([a.predicted, b.predicted]),
        )

    def __len__(self) -> int:
        return int(self.poses.shape[0])


@dataclass(frozen=True, eq=False)
class TrackWindow:
    """One track's trellis over the List Viterbi's window.

    Attributes
    ----------
    track_id : int
    frames : (L,) int array
        The window's frames, oldest first (a frame where the person was not found has no nodes).
    nodes : tuple of Nodes
        One per window frame.
    viterbi : WindowState
        The List Viterbi's state after the window's last frame.
    last_found : int
        The last frame with nodes.
    """

    track_id: int
    frames: IntArray
    nodes: tuple[Nodes, ...]
    viterbi: WindowState
    last_found: int

    def last_nodes(self) -> Nodes:
        """The nodes of the last frame that has any."""
        for n in reversed(self.nodes):
            if len(n):
                return n
        return Nodes.empty()


def hypothesis_angle_variances(config: TemporalConfig) -> dict[str, FloatArray]:
    """Each angle group's per-component variance of a hypothesis's error, radians squared.

    :attr:`TemporalConfig.hypothesis_angle_std_by_dof_deg` when given (the arms' two variances
    averaged: both arms share one Gaussian), else :attr:`TemporalConfig.hypothesis_angle_std_deg` for
    every angle.
    """
    if config.hypothesis_angle_std_by_dof_deg is None:
        e = float(np.deg2rad(config.hypothesis_angle_std_deg) ** 2)
        return {"torso": np.full(3, e), "head": np.full(2, e), "arm": np.full(4, e)}
    v = np.deg2rad(np.asarray(config.hypothesis_angle_std_by_dof_deg, dtype=np.float64)) ** 2
    # the motion model's groups (services.temporal.motion); one Gaussian serves both arms
    return {"torso": v[list(TORSO)], "head": v[list(HEAD)], "arm": 0.5 * (v[list(LEFT_ARM)] + v[list(RIGHT_ARM)])}


def between_hypotheses(motion: MotionModel, frames_apart: int, config: TemporalConfig) -> MotionModel:
    """The motion model for the change between two *hypotheses* ``frames_apart`` frames apart.

    Eq. 10 describes the change of the true pose. A hypothesis is the true pose plus its own error
    (the library's discretisation, the verification's choice), so the change between two hypotheses
    is the true change plus two independent errors: each group's covariance gains
    ``2 sigma_e^2`` on its diagonal, with ``sigma_e`` the angles' errors
    (:func:`hypothesis_angle_variances`) and :attr:`TemporalConfig.hypothesis_root_std_m` (root).
    Without it, a hypothesis a degree off its neighbour costs thousands of nats and the trellis
    follows whichever trajectory is smoothest, not the one the images support.
    """
    m = motion.scaled(frames_apart)
    e_angle = hypothesis_angle_variances(config)
    e_root = config.hypothesis_root_std_m**2
    if e_root == 0 and all(not np.any(v) for v in e_angle.values()):
        return m
    groups = {}
    for name, g in m.groups.items():
        e = np.full(g.mean.shape[0], e_root) if name == "root" else e_angle[name]
        groups[name] = Gaussian(g.mean, g.cov + 2.0 * np.diag(e), g.n)
    body = m.root_body
    if body is not None:
        body = Gaussian(body.mean, body.cov + 2.0 * e_root * np.eye(2), body.n)
    return replace(m, groups=groups, root_body=body)


def transition_log_prob(
    previous: Nodes, current: Nodes, frames_apart: int, motion: MotionModel, config: TemporalConfig
) -> FloatArray:
    """``(M_prev, M)`` weighted, floored log-probabilities of moving from each previous node to each current one
    (:func:`between_hypotheses`)."""
    m = between_hypotheses(motion, frames_apart, config)
    t = m.transition_log_prob(previous.poses, previous.roots, current.poses, current.roots)
    if config.body_frame_root:
        t = t + m.body_frame_log_ratio(previous.poses, previous.roots, current.roots)
    t = config.transition_weight * np.asarray(t, dtype=np.float64)
    if config.transition_floor is not None:
        t = np.maximum(t, config.transition_floor)
    return t


def extend(
    track: TrackWindow | None,
    track_id: int,
    frame: int,
    nodes: Nodes,
    motion: MotionModel,
    config: TemporalConfig,
) -> TrackWindow:
    """The track after one more frame (``track`` None: a new track starting at ``frame``).

    Raises
    ------
    ValueError
        If ``frame`` does not come after the track's last frame, or a new track starts without nodes.
    """
    if track is None:
        if not len(nodes):
            raise ValueError(f"a track cannot start without nodes (frame {frame})")
        state = list_viterbi_step(None, nodes.log_likelihood, None, frame, config.n_best, config.window)
        return TrackWindow(track_id, np.array([frame], dtype=np.int64), (nodes,), state, frame)
    if frame <= int(track.frames[-1]):
        raise ValueError(f"track {track.track_id}: frame {frame} does not come after {int(track.frames[-1])}")
    trans = None
    if len(nodes):
        trans = transition_log_prob(track.last_nodes(), nodes, frame - track.last_found, motion, config)
    state = list_viterbi_step(track.viterbi, nodes.log_likelihood, trans, frame, config.n_best, config.window)
    frames = np.append(track.frames, np.int64(frame))[-config.window :]
    held = (*track.nodes, nodes)[-config.window :]
    return TrackWindow(track.track_id, frames, held, state, frame if len(nodes) else track.last_found)


def best_nodes(track: TrackWindow) -> IntArray:
    """``(L,)`` node index of the best trajectory in each window frame (-1 where the frame has none)."""
    paths, _, frames = best_paths(track.viterbi, 1)
    if frames.shape[0] != track.frames.shape[0] or not np.array_equal(frames, track.frames):
        raise ValueError(
            f"track {track.track_id}: the List Viterbi's window {frames} is not the track's {track.frames}"
        )
    out: IntArray = np.asarray(paths[0], dtype=np.int64)
    return out
