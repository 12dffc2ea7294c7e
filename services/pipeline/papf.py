"""Stage 2 of ``papf``: the partitioned annealed particle filter baseline (:mod:`services.baselines.papf`) per person.

Per frame, in frame order: people are associated with tracks (:func:`services.pipeline.track.associate`,
as in the other configurations). The filter starts from the ground truth once per true person, as the
paper initialised it at each sequence's first frame: a track without particles whose detection is
matched (:func:`match_people`, the project's matching rule) to a true person whose filter was never
started gets all its particles at that person's true pose and root (``groundtruth_angles.json``); for
the people of the first frame that is the first frame, a person who enters later is started at their
own first frame (counted in :attr:`PapfState.late_inits`). The ground truth is never used again. When
pre-processing splits one person into a new track while their old one is still live (the detection's
root jumped further than ``track.max_step_m``), the new track takes over the old track's filter if that
track was not found in the frame and its last root lies within ``papf.takeover_m``; when
pre-processing loses a person for longer than ``papf.max_gap_frames`` their track ends, its filter
goes dormant, and a later track of an already started person takes over the nearest dormant filter
(by the last detection's root; counted in :attr:`PapfState.handovers`), continuing from its particles
as the original filter, which runs on every frame, would; a detection with neither (a false
detection) has no filter and no pose. Every frame a track's person is found in,
the filter runs its annealing layers (:func:`services.baselines.papf.papf_frame`) against the person's
stored stage-1 evidence, scored by the shape likelihood of Eq. 4 that verification uses
(:func:`services.verify.score` of :meth:`services.verify.Measurer.measure` over
:func:`services.verify.observations`), with the motion model's per-frame Gaussians, once per frame since
its last update (:func:`services.baselines.papf.partitions`), as diffusion. Its estimate is the person's
on-line answer (there is no smoothed answer).

Randomness comes from ``numpy.random.default_rng([seed, track id, frame])``, and the whole state
(:class:`PapfState`, the particles included) is the checkpoint, so a step recomputed after a
redelivery or a resume draws the same particles.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.baselines.papf import initial_particles, papf_frame, partitions
from services.body.model import N_DOF
from services.geometry.camera import Rig
from services.pipeline.config import PipelineConfig
from services.pipeline.evaluate import match_people
from services.pipeline.records import FrameAnswers, FrameObservation, PersonAnswer, TemporalStep
from services.pipeline.stages import Choice, GroundTruthFn, answer_frame, measurer_for
from services.pipeline.track import associate
from services.temporal.motion import MotionModel
from services.verify import Measurer, ViewObservation, observations, score

FloatArray = NDArray[np.float64]
TruePosesFn = Callable[[int], Mapping[int, tuple[FloatArray, FloatArray]]]
"""``true_poses(index) -> {true person id: ((13,) radians, (3,) metres)}`` (``groundtruth_angles.json``)."""

NO_TRUE_POSES = (
    "the sequence has no groundtruth_angles.json; the papf baseline needs it to initialise the filter at its "
    "first frame (posetrellis synth writes it)"
)


@dataclass(frozen=True, eq=False)
class PapfTrack:
    """One person's track and filter.

    Attributes
    ----------
    id : int
    root : (3,) float array, metres
        The last detection's root (for the association).
    last_seen : int
        The last frame its person was found in.
    particles : (N, 16) float array or None
        The filter's resampled particles after ``updated`` (None: never initialised, no true person matched).
    updated : int
        The frame the particles belong to.
    """

    id: int
    root: FloatArray
    last_seen: int
    particles: FloatArray | None
    updated: int


@dataclass(frozen=True, eq=False)
class PapfState:
    """What the PAPF stage carries from one frame to the next (its checkpoint)."""

    first_index: int | None = None
    last_index: int | None = None
    next_id: int = 0
    tracks: tuple[PapfTrack, ...] = ()
    late_inits: int = 0
    """Filters started from the ground truth after the sequence's first frame (people who entered later)."""
    handovers: int = 0
    """Tracks that took over a dormant filter (their person was lost for longer than ``max_gap_frames``)."""
    uninitialised: int = 0
    """Detections (person-frames) with no filter: neither a true person never started nor a dormant filter."""
    started: tuple[int, ...] = ()
    """The true people whose filters were started from the ground truth."""


def _true_person(position: FloatArray, true_poses: Mapping[int, tuple[FloatArray, FloatArray]]) -> int | None:
    """The true person a detection at ``position`` is matched to (None: none within the matching distance)."""
    ids = sorted(true_poses)
    if not ids:
        return None
    roots = np.array([true_poses[i][1] for i in ids], dtype=np.float64)
    pairs = match_people(np.asarray(position, dtype=np.float64).reshape(1, 3), roots)
    return ids[pairs[0][1]] if pairs else None


def papf_step(
    state: PapfState,
    observation: FrameObservation,
    config: PipelineConfig,
    rig: Rig,
    motion: MotionModel,
    measurer: Measurer,
    true_poses: Mapping[int, tuple[FloatArray, FloatArray]],
    truth: Mapping[int, FloatArray] | None = None,
) -> tuple[PapfState, FrameAnswers]:
    """The PAPF stage for one frame (see the module docstring).

    Parameters
    ----------
    state : PapfState
        After the previous frame (``PapfState()`` before the first).
    observation : FrameObservation
        The next frame (ascending order), with its people's evidence.
    config : PipelineConfig
        The ``papf`` configuration.
    rig : Rig
    motion : MotionModel
        At the sequence's frame rate (the diffusion).
    measurer : Measurer
        Verification's renderer for ``config.verify``.
    true_poses : mapping of true person id to ((13,) float array, (3,) float array)
        The frame's true poses and roots (``groundtruth_angles.json``), for initialising new tracks.
    truth : mapping of true person id to (8, 3) float array, metres, optional
        The frame's true joints for the errors (None: the sequence has none).
    """
    index = int(observation.index)
    if state.last_index is not None and index <= state.last_index:
        raise ValueError(f"frames must come in ascending order: {index} after {state.last_index}")
    pc = config.papf
    first = index if state.first_index is None else state.first_index
    start = time.perf_counter()
    people = observation.people
    live = {t.id: t for t in state.tracks if index - t.last_seen <= pc.max_gap_frames}
    dormant = {t.id: t for t in state.tracks if t.id not in live and t.particles is not None}
    roots = np.array([p.position for p in people], dtype=np.float64).reshape(-1, 3)
    ids, next_id = associate({i: t.root for i, t in live.items()}, roots, state.next_id, config.track.max_step_m)
    late, handovers, bare, started = state.late_inits, state.handovers, state.uninitialised, list(state.started)
    updated: dict[int, PapfTrack] = {}
    choices: list[Choice | None] = []
    for k, person in enumerate(people):
        tid = int(ids[k])
        old = live.get(tid)
        particles = None if old is None else old.particles
        since = 1 if old is None or old.particles is None else index - old.updated
        if particles is None:
            who = _true_person(person.position, true_poses)
            unseen = {
                i: t
                for i, t in live.items()
                if t.particles is not None
                and i not in ids
                and float(np.linalg.norm(t.root - roots[k])) <= pc.takeover_m
            }
            if who is not None and who not in started:
                particles = initial_particles(*true_poses[who], pc.particles)
                started.append(who)
                late += int(index != first)
            elif unseen:
                near = min(unseen, key=lambda i: (float(np.linalg.norm(unseen[i].root - roots[k])), i))
                particles, since = unseen[near].particles, index - unseen[near].updated
                del live[near]
                handovers += 1
            elif dormant:
                near = min(dormant, key=lambda i: (float(np.linalg.norm(dormant[i].root - roots[k])), i))
                particles, since = dormant[near].particles, index - dormant[near].updated
                del dormant[near]
                handovers += 1
        choice = None
        obs = [] if person.evidence is None else observations(person.evidence, rig, config.verify)
        if particles is not None and obs:

            def log_likelihood(poses: FloatArray, at: FloatArray, obs: list[ViewObservation] = obs) -> FloatArray:
                return score(measurer.measure(obs, poses, at), config.likelihoods)[0]

            rng = np.random.default_rng([config.seed, tid, index])
            parts = partitions(motion, since, scale=pc.diffusion_scale)
            out = papf_frame(particles, log_likelihood, parts, pc, rng)
            particles = out.particles
            est = out.estimate
            ll = float(log_likelihood(est[None, :N_DOF], est[None, N_DOF:])[0])
            choice = Choice(est[:N_DOF].copy(), est[N_DOF:].copy(), ll)
        elif particles is None:
            bare += 1
        choices.append(choice)
        was = index - since if choice is None and particles is not None else index
        updated[tid] = PapfTrack(tid, roots[k].copy(), index, particles, was)
    for tid, t in {**dormant, **live}.items():
        updated.setdefault(tid, t)
    answers, evaluation, _ = answer_frame(
        index,
        [int(i) for i in ids],
        choices,
        roots,
        [pc.particles * pc.layers if c is not None else 0 for c in choices],
        truth,
    )
    seconds = (time.perf_counter() - start) / max(len(people), 1)
    answers = [replace(a, seconds=seconds) for a in answers]
    new_state = PapfState(
        first, index, int(next_id), tuple(updated[t] for t in sorted(updated)), late, handovers, bare, tuple(started)
    )
    return new_state, FrameAnswers(index, tuple(sorted(answers, key=lambda a: a.person_id)), evaluation)


class PapfStage:
    """The PAPF stage as a stateful consumer of frames (a thin wrapper over :func:`papf_step`), with the
    interface of :class:`services.pipeline.temporal.TemporalStage`.

    Parameters
    ----------
    config : PipelineConfig
        The ``papf`` configuration.
    rig : Rig
        The sequence's cameras (its ``fps`` sets the motion model's frame rate).
    true_poses : callable
        ``true_poses(index) -> {true person id: (angles, root)}`` (``groundtruth_angles.json``).
    groundtruth : callable, optional
        ``groundtruth(index) -> {true person id: (8, 3) array}``; None without ground truth.
    state : PapfState, optional
        Where to resume (default: before the first frame).
    """

    def __init__(
        self,
        config: PipelineConfig,
        rig: Rig,
        true_poses: TruePosesFn | None,
        groundtruth: GroundTruthFn | None = None,
        state: PapfState | None = None,
    ) -> None:
        if not config.particle_filter:
            raise ValueError(f"configuration {config.name!r} is not the particle filter")
        if true_poses is None:
            raise ValueError(NO_TRUE_POSES)
        self.config = config
        self.rig = rig
        self.true_poses = true_poses
        self.groundtruth = groundtruth
        self.motion = config.motion.at_fps(float(rig.fps)) if rig.fps else config.motion
        self.measurer = measurer_for(config)
        self.state = state if state is not None else PapfState()

    def step(self, observation: FrameObservation) -> TemporalStep:
        """The next frame's answers (no smoothed ones)."""
        truth = self.groundtruth(observation.index) if self.groundtruth is not None else None
        self.state, out = papf_step(
            self.state,
            observation,
            self.config,
            self.rig,
            self.motion,
            self.measurer,
            self.true_poses(observation.index),
            truth,
        )
        return TemporalStep(out, ())

    def finish(self) -> tuple[PersonAnswer, ...]:
        return ()


def papf_counts(stage: object) -> dict[str, int] | None:
    """Late starts from the ground truth, handovers and detections without a filter (None for other stages)."""
    if not isinstance(stage, PapfStage):
        return None
    s = stage.state
    return {"late_inits": s.late_inits, "handovers": s.handovers, "uninitialised": s.uninitialised}
