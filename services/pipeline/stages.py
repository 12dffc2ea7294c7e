"""The two stages of a job, as pure functions over stage records (:mod:`services.pipeline.records`).

Stage 1 (:func:`detect_chunk`) runs per chunk of frames, in parallel: pre-processing (people,
regions of interest, scale, edges), single-view hypothesis generation and multi-view verification
of the detections, and the image evidence that later stages verify against. Its output is one
:class:`~services.pipeline.records.FrameObservation` per frame.

Stage 2 (:func:`trajectory_step`, and :class:`TrajectoryStage` over it) runs once per sequence,
in frame order: it associates people across frames (track ids) and selects each person's answer
per frame (for ``single``, the best verified hypothesis; the temporal configurations have their
own stage 2 in :mod:`services.pipeline.temporal`),
emitting :class:`~services.pipeline.records.PersonAnswer` records as it goes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.body.model import forward_kinematics, joint_distance
from services.geometry.camera import Rig
from services.hypotheses import Library, generate_candidates
from services.pipeline.config import PipelineConfig
from services.pipeline.evaluate import match_people
from services.pipeline.records import (
    Candidates,
    FrameAnswers,
    FrameEvaluation,
    FrameObservation,
    Hypotheses,
    PersonAnswer,
    PersonObservation,
    Pose3D,
    TrajectoryState,
    ViewRecord,
)
from services.pipeline.track import associate
from services.preprocess import Preprocessor
from services.preprocess.results import FramePreprocess
from services.verify import Measurer, VerifyConfig, gather_evidence, observations, verify

ReadFrame = Callable[[str, int], NDArray[np.uint8]]
GroundTruthFn = Callable[[int], Mapping[int, NDArray[np.float64]]]

_MEASURERS: dict[VerifyConfig, Measurer] = {}


def measurer_for(config: PipelineConfig) -> Measurer:
    """One measurer (its mesh) per process and verification configuration."""
    key = config.verify
    if key not in _MEASURERS:
        if len(_MEASURERS) >= 8:
            _MEASURERS.clear()
        _MEASURERS[key] = Measurer(config.verify)
    return _MEASURERS[key]


def _person_record(
    fp: FramePreprocess,
    person_id: int,
    rig: Rig,
    config: PipelineConfig,
    candidates: Candidates,
    hypotheses: Hypotheses,
    evidence: object,
) -> PersonObservation:
    person = next(p for p in fp.people if p.id == person_id)
    return PersonObservation(
        id=int(person.id),
        position=np.asarray(person.position, dtype=np.float64),
        lower=np.asarray(person.lower, dtype=np.float64),
        upper=np.asarray(person.upper, dtype=np.float64),
        height_m=float(person.height_m),
        n_voxels=int(person.n_voxels),
        views=tuple(
            ViewRecord(v.camera, tuple(int(x) for x in v.bbox), float(v.scale), bool(v.visible))  # type: ignore[arg-type]
            for v in fp.views_of(person_id)
        ),
        candidates=candidates,
        hypotheses=hypotheses,
        evidence=evidence,  # type: ignore[arg-type]
    )


def detect_frame(
    fp: FramePreprocess, rig: Rig, config: PipelineConfig, library: Library | None
) -> tuple[PersonObservation, ...]:
    """Hypothesis generation and verification of one pre-processed frame's people.

    With a ``library``, each person's candidates are generated, the best
    ``config.verify.max_hypotheses`` are verified against the evidence :func:`gather_evidence`
    keeps, and the best ``config.keep_candidates`` candidates and ``config.verify.keep`` verified
    hypotheses go into the record with the evidence. Without one, the records hold the detections
    only, and their evidence when stage 2 is the particle filter (``papf``), which verifies its own
    poses against it.
    """
    if library is None:
        return tuple(
            _person_record(
                fp,
                p.id,
                rig,
                config,
                Candidates.empty(),
                Hypotheses.empty(),
                gather_evidence(fp, p.id, rig, config.verify) if config.particle_filter else None,
            )
            for p in fp.people
        )
    cands = generate_candidates(fp, rig, library, config.hypotheses)
    measurer = measurer_for(config)
    m = config.verify.max_hypotheses
    people = []
    for person in fp.people:
        evidence = gather_evidence(fp, person.id, rig, config.verify)
        kept, hyps = Candidates.empty(), Hypotheses.empty()
        if person.id in cands:
            c = cands[person.id]
            n = min(len(c), config.keep_candidates)
            kept = Candidates(
                poses=np.ascontiguousarray(c.poses[:n], dtype=np.float64),
                roots=np.ascontiguousarray(c.roots[:n], dtype=np.float64),
                scores=np.ascontiguousarray(c.scores[:n], dtype=np.float64),
                total=len(c),
            )
            v = verify(
                observations(evidence, rig, config.verify),
                c.poses[:m],
                c.roots[:m],
                config.likelihoods,
                config.verify,
                measurer,
            )
            hyps = Hypotheses.from_verified(v, config.verify.keep)
        people.append(_person_record(fp, person.id, rig, config, kept, hyps, evidence))
    return tuple(people)


def detect_frames(
    read_frame: ReadFrame,
    rig: Rig,
    chunk: Sequence[int],
    all_indices: Sequence[int],
    config: PipelineConfig,
    backgrounds: Mapping[str, Sequence[NDArray[np.uint8]]] | None = None,
    library: Library | None = None,
) -> Iterator[FrameObservation]:
    """Stage 1 for one chunk of frame indices (one of :func:`services.pipeline.config.job_chunks`), frame
    by frame: each frame is pre-processed (the background model warmed up from the frames before the
    chunk), then its people go through :func:`detect_frame`, and its record is yielded at once (a job
    stores it while the chunk goes on, so that its trajectory stage can follow).

    Yields
    ------
    FrameObservation
        One per frame of the chunk, in order; ``seconds`` is the frame's own compute time (the first
        frame's includes the chunk's seeding and warm-up).

    Raises
    ------
    ValueError
        If ``library`` is given without the configuration naming one or the other way round, or the
        chunk is not one of the job's chunks.
    """
    if (library is None) != (config.library is None):
        raise ValueError("detect_chunk needs the library exactly when the configuration names one")
    frames = [int(i) for i in chunk]
    if not frames:
        return
    start = time.perf_counter()
    # frame by frame, so that a chunk's pre-processed frames (full-size masks) are not all held at once
    pre = Preprocessor(read_frame, rig, list(all_indices), config.preprocess, backgrounds)
    for index in frames:
        fp = pre.process(index)
        people = detect_frame(fp, rig, config, library)
        now = time.perf_counter()
        yield FrameObservation(
            index=int(fp.index),
            people=people,
            timings_ms={k: float(v) for k, v in fp.timings_ms.items()},
            seconds=now - start,
        )
        start = time.perf_counter()


def detect_chunk(
    read_frame: ReadFrame,
    rig: Rig,
    chunk: Sequence[int],
    all_indices: Sequence[int],
    config: PipelineConfig,
    backgrounds: Mapping[str, Sequence[NDArray[np.uint8]]] | None = None,
    library: Library | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[FrameObservation]:
    """:func:`detect_frames` of a whole chunk; ``progress`` is called with the number of frames done after
    each one.

    Returns
    -------
    list of FrameObservation
        One per frame of the chunk, in order; ``seconds`` is the chunk's compute time per frame.
    """
    out = []
    for obs in detect_frames(read_frame, rig, chunk, all_indices, config, backgrounds, library):
        out.append(obs)
        if progress is not None:
            progress(len(out))
    per_frame = sum(o.seconds for o in out) / max(len(out), 1)
    return [replace(o, seconds=per_frame) for o in out]


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Choice:
    """The pose chosen as a person's answer in a frame (by stage 2), with its verification score."""

    pose: NDArray[np.float64]
    root: NDArray[np.float64]
    log_likelihood: float | None
    predicted: bool = False


def smoothed_pose(pose: NDArray[np.float64], root: NDArray[np.float64], truth: NDArray[np.float64] | None) -> Pose3D:
    """A pose as an answer: its joints, and its Eq. 8 error (cm) against ``truth (8, 3)`` when given."""
    joints = np.asarray(forward_kinematics(pose, root)[0], dtype=np.float64)
    err = None if truth is None else float(joint_distance(joints, truth) * 100.0)
    return Pose3D(
        root=np.asarray(root, dtype=np.float64).copy(),
        angles=np.asarray(pose, dtype=np.float64).copy(),
        joints=joints,
        error_cm=err,
    )


def answer_frame(
    index: int,
    person_ids: Sequence[int],
    choices: Sequence[Choice | None],
    detected_roots: NDArray[np.float64],
    candidate_counts: Sequence[int],
    truth: Mapping[int, NDArray[np.float64]] | None,
) -> tuple[list[PersonAnswer], FrameEvaluation | None, list[NDArray[np.float64] | None]]:
    """One frame's answers from each person's chosen pose, matched to the ground truth.

    Parameters
    ----------
    index : int
    person_ids : sequence of int
        Track id of each person of the frame.
    choices : sequence of Choice or None
        Each person's chosen pose (None: no pose; the answer is the detection's root only).
    detected_roots : (P, 3) float array, metres
        The pre-processing's root of each person (the answer's root without a pose).
    candidate_counts : sequence of int
    truth : mapping of true person id to (8, 3) float array, metres, or None
        The frame's ground truth; None without ground truth.

    Returns
    -------
    answers : list of PersonAnswer
        In the people's order; ``seconds`` is 0 (the caller sets it).
    evaluation : FrameEvaluation or None
        None without ground truth.
    matched : list of (8, 3) float array or None
        The true joints each person was matched to.
    """
    answer_roots = np.array(
        [c.root if c is not None else detected_roots[k] for k, c in enumerate(choices)], dtype=np.float64
    ).reshape(-1, 3)
    truth_of = dict(truth or {})
    true_ids = sorted(truth_of)
    true_roots = np.array([truth_of[t][0] for t in true_ids], dtype=np.float64).reshape(-1, 3)
    pairs = dict(match_people(answer_roots, true_roots))
    evaluation = None
    if truth is not None:
        evaluation = FrameEvaluation(
            frame_index=index,
            truth=len(true_ids),
            answered=sum(1 for k in pairs if choices[k] is not None),
            false_answers=len(choices) - len(pairs),
        )
    answers, matched = [], []
    for k, c in enumerate(choices):
        t = truth_of[true_ids[pairs[k]]] if k in pairs else None
        matched.append(t)
        root_err = None if t is None else float(np.linalg.norm(answer_roots[k] - true_roots[pairs[k]]) * 100.0)
        online = (
            Pose3D(root=answer_roots[k].copy(), angles=None, joints=None, error_cm=None)
            if c is None
            else smoothed_pose(c.pose, c.root, t)
        )
        answers.append(
            PersonAnswer(
                frame_index=index,
                person_id=int(person_ids[k]),
                online=online,
                smoothed=None,
                root_error_cm=root_err,
                log_likelihood=None if c is None or c.log_likelihood is None else _finite_or_none(c.log_likelihood),
                candidate_count=int(candidate_counts[k]),
                seconds=0.0,
            )
        )
    return answers, evaluation, matched


def trajectory_step(
    state: TrajectoryState,
    observation: FrameObservation,
    config: PipelineConfig,
    truth: Mapping[int, NDArray[np.float64]] | None = None,
) -> tuple[TrajectoryState, FrameAnswers]:
    """Stage 2 of ``single`` for one frame: track ids for its people and each one's best verified hypothesis.

    Parameters
    ----------
    state : TrajectoryState
        After the previous frame (``TrajectoryState()`` before the first).
    observation : FrameObservation
        The next frame; frames must come in ascending order.
    config : PipelineConfig
    truth : mapping of true person id to (8, 3) float array, metres, optional
        The frame's ground-truth joints, for the errors and the frame's evaluation; None when the
        sequence has no ground truth (an empty mapping: a frame without any true person).

    Returns
    -------
    state : TrajectoryState
    answers : FrameAnswers
        One answer per person, sorted by track id (``seconds`` is this step's compute time per person),
        and with ``truth`` the frame's :class:`~services.pipeline.records.FrameEvaluation`.
    """
    index = int(observation.index)
    if state.last_index is not None and index <= state.last_index:
        raise ValueError(f"frames must come in ascending order: {index} after {state.last_index}")
    start = time.perf_counter()
    people = observation.people
    roots = np.array([p.position for p in people], dtype=np.float64).reshape(-1, 3)
    ids, next_id = associate(state.live(), roots, state.next_id, config.track.max_step_m)
    choices = [
        Choice(p.hypotheses.poses[0], p.hypotheses.roots[0], float(p.hypotheses.log_likelihood[0]))
        if len(p.hypotheses)
        else None
        for p in people
    ]
    answers, evaluation, _ = answer_frame(index, ids, choices, roots, [int(p.candidates.total) for p in people], truth)
    seconds = (time.perf_counter() - start) / max(len(people), 1)
    answers = [replace(a, seconds=seconds) for a in answers]
    new_state = TrajectoryState(
        last_index=index,
        next_id=int(next_id),
        track_ids=np.asarray(ids, dtype=np.int64),
        track_roots=roots.copy(),
    )
    return new_state, FrameAnswers(index, tuple(sorted(answers, key=lambda a: a.person_id)), evaluation)


class TrajectoryStage:
    """Stage 2 as a stateful consumer of frames: a thin wrapper over :func:`trajectory_step`.

    Parameters
    ----------
    config : PipelineConfig
    groundtruth : callable, optional
        ``groundtruth(index) -> {true person id: (8, 3) array}`` for errors; None without ground truth.
    state : TrajectoryState, optional
        Where to resume (default: before the first frame).
    """

    def __init__(
        self,
        config: PipelineConfig,
        groundtruth: GroundTruthFn | None = None,
        state: TrajectoryState | None = None,
    ) -> None:
        self.config = config
        self.groundtruth = groundtruth
        self.state = state if state is not None else TrajectoryState()

    def step(self, observation: FrameObservation) -> FrameAnswers:
        """The answers of the next frame (one per person, by track id) and its evaluation."""
        truth = self.groundtruth(observation.index) if self.groundtruth is not None else None
        self.state, out = trajectory_step(self.state, observation, self.config, truth)
        return out
