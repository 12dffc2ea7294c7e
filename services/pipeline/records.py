"""What passes between the stages of a job: frozen records of arrays, never nested dicts.

Stage 1 (:func:`services.pipeline.stages.detect_chunk`) produces one :class:`FrameObservation` per
frame: per person the detection (root estimate, bounds, regions of interest per view), the best
single-view candidates, the verified hypotheses with their total and per-part log-likelihoods and
candidate ranks, and the image evidence later stages verify against. Stage 2
(:class:`services.pipeline.stages.TrajectoryStage`) turns them, in frame order, into one
:class:`PersonAnswer` per person and frame, carrying a :class:`TrajectoryState` from frame to
frame. Their stored forms (JSON and binary arrays) exist only at the storage edge:
:mod:`services.io.records` for observations and states, the repositories for answers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from services.temporal.sampling import PredictionCounts
from services.temporal.trellis import TrackWindow
from services.texture.adapt import TrackTexture
from services.verify.evidence import PersonEvidence
from services.verify.verify import Verified

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Candidates:
    """A person's single-view candidates (3D poses from hypothesis generation), best matching score first.

    Attributes
    ----------
    poses : (K, 13) float array, radians
    roots : (K, 3) float array, metres, world frame
    scores : (K,) float array
        Matching scores (lower is better).
    total : int
        How many candidates hypothesis generation produced (``K`` is at most the kept number).
    """

    poses: FloatArray
    roots: FloatArray
    scores: FloatArray
    total: int

    @classmethod
    def empty(cls) -> Candidates:
        return cls(np.zeros((0, 13)), np.zeros((0, 3)), np.zeros(0), 0)

    def __len__(self) -> int:
        return int(self.poses.shape[0])


@dataclass(frozen=True)
class VerifyStats:
    """What verification of one person-frame cost: hypotheses given, evaluated, cluster prototypes,
    clusters expanded, observations (cameras) measured against, milliseconds."""

    hypotheses: int = 0
    evaluated: int = 0
    prototypes: int = 0
    expanded: int = 0
    observations: int = 0
    ms: float = 0.0


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """A person's verified hypotheses in one frame, best first.

    Attributes
    ----------
    poses : (M, 13) float array, radians
    roots : (M, 3) float array, metres, world frame
    log_likelihood : (M,) float array
        ``log p(O | pi)`` (natural log).
    part_log_likelihood : (M, 3) float array
        Per part group (torso and head, left arm, right arm); ``-inf`` where no camera saw the group.
    shape_distance : (M,) float array, pixels at the matching scale
        ``D_s`` summed over ``cameras``.
    cameras : (M,) int array
        Observations that measured each hypothesis.
    candidate_rank : (M,) int array
        Position of each in the list that was verified (the candidates by matching score).
    stats : VerifyStats
    """

    poses: FloatArray
    roots: FloatArray
    log_likelihood: FloatArray
    part_log_likelihood: FloatArray
    shape_distance: FloatArray
    cameras: IntArray
    candidate_rank: IntArray
    stats: VerifyStats = field(default_factory=VerifyStats)

    @classmethod
    def empty(cls) -> Hypotheses:
        return cls(
            np.zeros((0, 13)),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros(0, dtype=np.int64),
            np.zeros(0, dtype=np.int64),
        )

    @classmethod
    def from_verified(cls, v: Verified, keep: int) -> Hypotheses:
        """The best ``keep`` of a verification result."""
        n = min(len(v), keep)
        s = v.stats
        return cls(
            poses=np.ascontiguousarray(v.poses[:n], dtype=np.float64),
            roots=np.ascontiguousarray(v.roots[:n], dtype=np.float64),
            log_likelihood=np.ascontiguousarray(v.log_likelihood[:n], dtype=np.float64),
            part_log_likelihood=np.ascontiguousarray(v.part_log_likelihood[:n], dtype=np.float64),
            shape_distance=np.ascontiguousarray(v.shape_distance[:n], dtype=np.float64),
            cameras=np.ascontiguousarray(v.cameras[:n], dtype=np.int64),
            candidate_rank=np.ascontiguousarray(v.index[:n], dtype=np.int64),
            stats=VerifyStats(
                hypotheses=int(s.get("hypotheses", 0)),
                evaluated=int(s.get("evaluated", 0)),
                prototypes=int(s.get("prototypes", 0)),
                expanded=int(s.get("expanded", 0)),
                observations=int(s.get("observations", 0)),
                ms=float(s.get("ms", 0.0)),
            ),
        )

    def __len__(self) -> int:
        return int(self.poses.shape[0])


@dataclass(frozen=True)
class ViewRecord:
    """Where one camera sees one person: the region of interest ``(u0, v0, w, h)`` (pixels, full image),
    the matching scale, and whether enough of the person projects into the image."""

    camera: str
    bbox: tuple[int, int, int, int]
    scale: float
    visible: bool


@dataclass(frozen=True, eq=False)
class PersonObservation:
    """Stage 1's record of one person in one frame.

    Attributes
    ----------
    id : int
        The pre-processing's id within the frame (not the track id).
    position : (3,) float array, metres
        Root estimate from the carved volume.
    lower, upper : (3,) float array, metres
        Bounds of the person's voxels.
    height_m : float
    n_voxels : int
    views : tuple of ViewRecord
        One per camera, in rig order.
    candidates : Candidates
    hypotheses : Hypotheses
    evidence : PersonEvidence or None
        What verification needs again in later stages (None without a library).
    """

    id: int
    position: FloatArray
    lower: FloatArray
    upper: FloatArray
    height_m: float
    n_voxels: int
    views: tuple[ViewRecord, ...]
    candidates: Candidates
    hypotheses: Hypotheses
    evidence: PersonEvidence | None = None


@dataclass(frozen=True, eq=False)
class FrameObservation:
    """Stage 1's record of one frame: its people, per-step milliseconds and compute seconds."""

    index: int
    people: tuple[PersonObservation, ...]
    timings_ms: Mapping[str, float]
    seconds: float

    @property
    def candidate_count(self) -> int:
        """Single-view candidates produced for all people of the frame."""
        return sum(p.candidates.total for p in self.people)


@dataclass(frozen=True, eq=False)
class Pose3D:
    """A pose in the world: the 13 angles (None without one), the root, and the 8 joints (None without a pose)."""

    root: FloatArray
    angles: FloatArray | None
    joints: FloatArray | None
    error_cm: float | None = None
    """Eq. 8 distance to the matched true person, cm (None without a pose or a match)."""


@dataclass(frozen=True, eq=False)
class PersonAnswer:
    """The answer for one person (a track) in one frame.

    Attributes
    ----------
    frame_index : int
    person_id : int
        Track id, stable across frames.
    online : Pose3D
        The answer at time ``t`` from the frames up to ``t``.
    smoothed : Pose3D or None
        The answer once later frames have been seen (the temporal window), None until it exists.
    root_error_cm : float or None
        Distance of the answer's root to the matched true person's, cm.
    log_likelihood : float or None
        The answer's verification score ``log p(O | pi)``.
    candidate_count : int
        Single-view candidates hypothesis generation produced for the person in this frame.
    seconds : float
        This stage's compute time for the person in this frame.
    """

    frame_index: int
    person_id: int
    online: Pose3D
    smoothed: Pose3D | None
    root_error_cm: float | None
    log_likelihood: float | None
    candidate_count: int
    seconds: float


@dataclass(frozen=True)
class FrameEvaluation:
    """How a frame's answers compare with its ground truth (the counts every result reports).

    A true person is *answered* when an answer with a pose is matched to them (roots within
    :data:`services.pipeline.evaluate.MATCH_DISTANCE_M`); otherwise *missed*: no answer, an answer
    without a pose, or an answer whose root is farther than that. An answer matched to no true
    person is a *false answer*.

    Attributes
    ----------
    frame_index : int
    truth : int
        True people in the frame.
    answered : int
    false_answers : int
    """

    frame_index: int
    truth: int
    answered: int
    false_answers: int

    @property
    def missed(self) -> int:
        return self.truth - self.answered


@dataclass(frozen=True, eq=False)
class FrameAnswers:
    """Stage 2's output for one frame: one answer per person (by track id) and, with ground truth,
    the frame's evaluation."""

    frame_index: int
    answers: tuple[PersonAnswer, ...]
    evaluation: FrameEvaluation | None


@dataclass(frozen=True, eq=False)
class TemporalStep:
    """One frame's output of a stage 2 (:mod:`services.pipeline.temporal`, :mod:`services.pipeline.papf`): its
    on-line answers (and evaluation), and answers of earlier frames now smoothed."""

    frame: FrameAnswers
    smoothed: tuple[PersonAnswer, ...]


@dataclass(frozen=True, eq=False)
class TrajectoryState:
    """What the trajectory stage carries from one frame to the next.

    Attributes
    ----------
    last_index : int or None
        The last frame consumed (frames must come in ascending order).
    next_id : int
        The first unused track id.
    track_ids : (T,) int array
        Live tracks.
    track_roots : (T, 3) float array, metres
        Each live track's last root estimate.
    """

    last_index: int | None = None
    next_id: int = 0
    track_ids: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    track_roots: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    def live(self) -> dict[int, FloatArray]:
        """The live tracks as ``{track id: (3,) root}``."""
        return {int(i): self.track_roots[k] for k, i in enumerate(self.track_ids)}


@dataclass(frozen=True, eq=False)
class Pending:
    """An on-line answer waiting for its smoothed pose, with the true joints it was matched to (or None)."""

    answer: PersonAnswer
    truth: FloatArray | None


@dataclass(frozen=True, eq=False)
class Track:
    """One person over time: the last root found, the frame it was found in, the trellis, pending answers,
    and (``st-det-pred``) the adapted texture."""

    id: int
    root: FloatArray
    last_seen: int
    window: TrackWindow | None
    pending: tuple[Pending, ...] = ()
    texture: TrackTexture | None = None


@dataclass(frozen=True, eq=False)
class TemporalState:
    """What the temporal stage carries from one frame to the next (its checkpoint)."""

    last_index: int | None = None
    next_id: int = 0
    tracks: tuple[Track, ...] = ()
    predictions: PredictionCounts = field(default_factory=PredictionCounts)
