"""Stage 2 of the temporal configurations (``s-det``, ``s-det-pred``): a List Viterbi trellis per person.

Per frame, in frame order: people are associated with tracks (:func:`services.pipeline.track.associate`
against every track found within the last ``temporal.max_gap_frames`` frames); each track's nodes are
its person's verified detections (all that stage 1 kept) and, with predictions, ``temporal.predictions``
poses predicted from the track's N best trajectories (:func:`services.temporal.predict.predict`) and
verified here against the same stored evidence as the detections. The nodes join the track's trellis
(:func:`services.temporal.trellis.extend`); the on-line answer is the best trajectory's end, the
smoothed answer of a frame is the best trajectory's node there when the frame is about to leave the
window (or when the track or the sequence ends). A track whose person is not found in a frame gets
an empty frame (detections only) or its predictions at a neutral likelihood (with predictions), which
bridges the gap; after ``max_gap_frames`` frames without its person the track ends.

With ``st-det-pred`` each track also carries its adapted texture (:class:`services.texture.TrackTexture`):
once some of its texels are known, every node of the frame (detections and predictions alike) adds the
texture term ``log p(D_t)`` (Eq. 7, over the observations with an image; unknown texels do not count), and
after the frame joins the trellis each part group may adapt its texture from the best of the optimal
trajectory's last five poses (:mod:`services.texture.adapt`), reading that frame's images again.

Randomness (the predictions) is drawn from ``numpy.random.default_rng([seed, track id, frame])``, so a
step recomputed after a redelivery draws the same predictions; the whole state is a frozen
:class:`TemporalState` that :mod:`services.io.records` stores as the trajectory checkpoint.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, replace

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.pipeline.config import PipelineConfig
from services.pipeline.papf import PapfStage, PapfState, TruePosesFn
from services.pipeline.records import (
    FrameAnswers,
    FrameObservation,
    Pending,
    PersonAnswer,
    PersonObservation,
    TemporalState,
    TemporalStep,
    Track,
    TrajectoryState,
)
from services.pipeline.stages import (
    Choice,
    GroundTruthFn,
    ReadFrame,
    TrajectoryStage,
    answer_frame,
    measurer_for,
    smoothed_pose,
)
from services.pipeline.track import associate
from services.temporal.motion import MotionModel
from services.temporal.sampling import predict
from services.temporal.trellis import Nodes, TrackWindow, best_nodes, extend
from services.texture.acquire import acquire
from services.texture.adapt import GROUP_NAMES, TrackTexture, choose_frames, part_thresholds
from services.texture.kalman import kalman_step
from services.texture.texels import TexelGrid, texel_grid, texture_model
from services.verify import Measurer, TextureModel, observations, texture_term, verify

FloatArray = NDArray[np.float64]
ImagesFn = Callable[[int], Mapping[str, NDArray[np.uint8]]]
"""``images(frame index) -> {camera name: (H, W, 3) uint8 image}``: a frame's images from the stored sequence."""


def detection_nodes(person: PersonObservation) -> Nodes:
    """A person's verified detections as trellis nodes (those with a finite log-likelihood)."""
    h = person.hypotheses
    ok = np.isfinite(h.log_likelihood)
    return Nodes(h.poses[ok], h.roots[ok], h.log_likelihood[ok], np.zeros(int(ok.sum()), dtype=bool))


def _finalize(track: Track, upto: int | None) -> tuple[Track, list[PersonAnswer]]:
    """Smoothed answers for the pending frames ``<= upto`` (all with None) from the best trajectory."""
    if track.window is None or not track.pending:
        return track, []
    best = best_nodes(track.window)
    where = {int(f): k for k, f in enumerate(track.window.frames)}
    out, keep = [], []
    for p in track.pending:
        f = p.answer.frame_index
        if upto is not None and f > upto:
            keep.append(p)
            continue
        k = where.get(f)
        if k is None or best[k] < 0:
            out.append(p.answer)
            continue
        node = int(best[k])
        n = track.window.nodes[k]
        out.append(replace(p.answer, smoothed=smoothed_pose(n.poses[node], n.roots[node], p.truth)))
    return replace(track, pending=tuple(keep)), out


def _per_observation(part_ll: FloatArray, cameras: NDArray[np.int64]) -> FloatArray:
    """``(n, G)`` part log-likelihoods divided by the observations that measured each hypothesis."""
    out: FloatArray = np.asarray(part_ll, dtype=np.float64) / np.maximum(np.asarray(cameras), 1)[:, None]
    return out


def track_texture_model(texture: TrackTexture | None, grid: TexelGrid, config: PipelineConfig) -> TextureModel | None:
    """The texture verification measures ``D_t`` with: the filters' state on verification's mesh (None
    while no texel is known)."""
    if texture is None or not texture.known.any():
        return None
    return texture_model(grid, texture.mean, texture.known, config.verify.mesh)


def adapt_texture(
    texture: TrackTexture,
    window: TrackWindow,
    grid: TexelGrid,
    config: PipelineConfig,
    rig: Rig,
    images: ImagesFn,
) -> TrackTexture:
    """One frame's adaptation of a track's texture (after the frame joined the trellis and ``texture``
    remembered it): per part group, the best above the threshold (:func:`services.texture.choose_frames`)
    of the optimal trajectory's ``texture.history`` poses ending ``texture.settle_frames`` frames back gives
    its texels' measurements; every texel's filter steps."""
    tx = config.texture
    best = best_nodes(window)
    where = {int(f): k for k, f in enumerate(window.frames)}
    # the remembered frames at least settle_frames behind the newest (all of them at 0)
    H, G = max(len(texture.frames) - tx.settle_frames, 0), len(GROUP_NAMES)
    ll = np.full((H, G), -np.inf)
    picked: list[tuple[int, int]] = []
    for h, f in enumerate(texture.frames[:H]):
        k = where.get(int(f))
        node = int(best[k]) if k is not None else -1
        picked.append((-1 if k is None else k, node))
        if node >= 0 and node < len(texture.part_ll[h]):
            ll[h] = texture.part_ll[h][node]
    chosen = choose_frames(ll, texture.thresholds[:H], texture.frames[:H], texture.last_adapted)
    z = np.zeros_like(texture.mean)
    seen = np.zeros(len(grid), dtype=bool)
    group = grid.group
    for f in sorted({int(c) for c in chosen if c >= 0}):
        k, node = picked[int(np.flatnonzero(texture.frames == f)[0])]
        n = window.nodes[k]
        frame_images = images(f)
        ob = acquire(
            grid,
            n.poses[node],
            n.roots[node],
            list(rig.cameras),
            [frame_images.get(name) for name in rig.names],
            occluder_mesh=tx.occluder_mesh,
            occlusion_tolerance_m=tx.occlusion_tolerance_m,
            min_cos=tx.min_cos,
        )
        take = ob.seen & np.isin(group, np.flatnonzero(chosen == f))
        z[take] = ob.colors[take]
        seen |= take
    mean, var = kalman_step(texture.mean, texture.var, z, seen, tx.process_var, tx.measurement_var)
    last = np.where(chosen >= 0, chosen, texture.last_adapted)
    return replace(
        texture, mean=mean, var=var, last_adapted=last, adaptations=texture.adaptations + int((chosen >= 0).sum())
    )


def temporal_step(
    state: TemporalState,
    observation: FrameObservation,
    config: PipelineConfig,
    rig: Rig,
    motion: MotionModel,
    measurer: Measurer,
    truth: Mapping[int, FloatArray] | None = None,
    images: ImagesFn | None = None,
    grid: TexelGrid | None = None,
) -> tuple[TemporalState, TemporalStep]:
    """The temporal stage for one frame (see the module docstring).

    Parameters
    ----------
    state : TemporalState
        After the previous frame (``TemporalState()`` before the first).
    observation : FrameObservation
        The next frame (ascending order), with its people's evidence (stage 1 with a library).
    config : PipelineConfig
        A temporal configuration (``s-det``, ``s-det-pred``).
    rig : Rig
        The sequence's cameras, for verifying predictions.
    motion : MotionModel
        At the sequence's frame rate.
    measurer : Measurer
        Verification's renderer for ``config.verify``.
    truth : mapping of true person id to (8, 3) float array, metres, optional
        The frame's ground truth (None: the sequence has none).
    images : callable, optional
        A frame's images (``st-det-pred`` needs them: the texture's colours).
    grid : TexelGrid, optional
        The texels (``st-det-pred``; default :func:`services.texture.texel_grid` at ``config.texture.texels``).
    """
    index = int(observation.index)
    textured = config.textured
    if textured and images is None:
        raise ValueError(f"configuration {config.name!r} adapts texture and needs the frames' images")
    if textured and grid is None:
        grid = texel_grid(measurer.body, *config.texture.texels)
    if state.last_index is not None and index <= state.last_index:
        raise ValueError(f"frames must come in ascending order: {index} after {state.last_index}")
    tc = config.temporal
    with_predictions = config.predicts
    start = time.perf_counter()
    people = observation.people
    live = {t.id: t for t in state.tracks if index - t.last_seen <= tc.max_gap_frames}
    smoothed: list[PersonAnswer] = []
    for t in state.tracks:
        if t.id not in live:
            _, out = _finalize(t, None)
            smoothed.extend(out)
    roots = np.array([p.position for p in people], dtype=np.float64).reshape(-1, 3)
    ids, next_id = associate({i: t.root for i, t in live.items()}, roots, state.next_id, config.track.max_step_m)
    counts = state.predictions
    updated: dict[int, Track] = {}
    choices: list[Choice | None] = []
    for k, person in enumerate(people):
        tid = int(ids[k])
        old = live.get(tid)
        nodes = detection_nodes(person)
        h = person.hypotheses
        ok_det = np.isfinite(h.log_likelihood)
        part_ll = [_per_observation(h.part_log_likelihood[ok_det], h.cameras[ok_det])]
        texture = None if not textured or grid is None else (old.texture if old is not None else None)
        model = track_texture_model(texture, grid, config) if grid is not None else None
        obs = None
        if person.evidence is not None:
            frame_images = images(index) if model is not None and images is not None else None
            obs = observations(person.evidence, rig, config.verify, frame_images)
        if model is not None and obs and len(nodes):
            # the detections were verified by shape in stage 1: add the texture term, as for the predictions
            d = measurer.measure(obs, nodes.poses, nodes.roots, model, shape=False)
            nodes = replace(nodes, log_likelihood=nodes.log_likelihood + texture_term(d, config.likelihoods))
        if with_predictions and old is not None and old.window is not None and obs is not None:
            rng = np.random.default_rng([config.seed, tid, index])
            pred, c = predict(old.window, index, motion, tc, rng, motion.fps, observed_root=person.position)
            counts = counts + c
            if len(pred):
                v = verify(obs, pred.poses, pred.roots, config.likelihoods, config.verify, measurer, model)
                ok = np.isfinite(v.log_likelihood)
                nodes = Nodes.join(
                    nodes,
                    Nodes(v.poses[ok], v.roots[ok], v.log_likelihood[ok], np.ones(int(ok.sum()), dtype=bool)),
                )
                part_ll.append(_per_observation(v.part_log_likelihood[ok], v.cameras[ok]))
        window = old.window if old is not None else None
        if window is not None or len(nodes):
            window = extend(window, tid, index, nodes, motion, tc)
        if textured and grid is not None and images is not None and window is not None:
            texture = texture if texture is not None else TrackTexture.empty(len(grid))
            thresholds = part_thresholds(config.likelihoods.parts, len(obs or ()), config.texture.adapt_quantile)
            texture = texture.remember(index, np.concatenate(part_ll), thresholds, config.texture.remembered)
            texture = adapt_texture(texture, window, grid, config, rig, images)
        choice = None
        if window is not None and len(nodes):
            best = int(best_nodes(window)[-1])
            n = window.nodes[-1]
            choice = Choice(n.poses[best], n.roots[best], float(n.log_likelihood[best]), bool(n.predicted[best]))
        choices.append(choice)
        pending = old.pending if old is not None else ()
        updated[tid] = Track(tid, roots[k].copy(), index, window, pending, texture)
    for tid, t in live.items():
        if tid in updated:
            continue
        window = t.window
        if window is not None:
            gap_nodes = Nodes.empty()
            if with_predictions:
                rng = np.random.default_rng([config.seed, tid, index])
                pred, c = predict(window, index, motion, tc, rng, motion.fps)
                counts = counts + c
                # no evidence of the person in this frame: every prediction alike (a neutral likelihood)
                gap_nodes = replace(pred, log_likelihood=np.zeros(len(pred)))
            window = extend(window, tid, index, gap_nodes, motion, tc)
        texture = t.texture
        if texture is not None and window is not None and grid is not None and images is not None:
            # no evidence of the person: nothing to adapt from in this frame, but the filters age
            G = len(GROUP_NAMES)
            texture = texture.remember(
                index, np.full((len(gap_nodes), G), -np.inf), np.full(G, np.inf), config.texture.remembered
            )
            texture = adapt_texture(texture, window, grid, config, rig, images)
        updated[tid] = replace(t, window=window, texture=texture)
    answers, evaluation, matched = answer_frame(
        index,
        [int(i) for i in ids],
        choices,
        roots,
        [int(p.candidates.total) for p in people],
        truth,
    )
    seconds = (time.perf_counter() - start) / max(len(people), 1)
    answers = [replace(a, seconds=seconds) for a in answers]
    tracks = []
    for tid in sorted(updated):
        t = updated[tid]
        if tid in ids:
            k = ids.index(tid)
            a = next(x for x in answers if x.person_id == tid)
            if choices[k] is not None:
                t = replace(t, pending=(*t.pending, Pending(a, matched[k])))
        if t.window is not None and t.window.frames.shape[0] >= tc.window:
            # the window's oldest frame leaves it with the next frame: its smoothed answer is final now
            t, out = _finalize(t, int(t.window.frames[0]))
            smoothed.extend(out)
        tracks.append(t)
    new_state = TemporalState(index, int(next_id), tuple(tracks), counts)
    frame = FrameAnswers(index, tuple(sorted(answers, key=lambda a: a.person_id)), evaluation)
    return new_state, TemporalStep(frame, tuple(smoothed))


def temporal_finish(state: TemporalState) -> tuple[TemporalState, tuple[PersonAnswer, ...]]:
    """The smoothed answers still pending at the end of the sequence; the state with none pending."""
    out: list[PersonAnswer] = []
    tracks = []
    for t in state.tracks:
        t2, o = _finalize(t, None)
        out.extend(o)
        tracks.append(t2)
    return replace(state, tracks=tuple(tracks)), tuple(out)


class TemporalStage:
    """The temporal stage as a stateful consumer of frames: a thin wrapper over :func:`temporal_step`.

    Parameters
    ----------
    config : PipelineConfig
        A temporal configuration.
    rig : Rig
        The sequence's cameras (its ``fps`` sets the motion model's frame rate).
    groundtruth : callable, optional
        ``groundtruth(index) -> {true person id: (8, 3) array}``; None without ground truth.
    state : TemporalState, optional
        Where to resume (default: before the first frame).
    read_frame : callable, optional
        ``read_frame(camera, index) -> (H, W, 3) uint8 image`` of the stored sequence (``st-det-pred``
        needs it; the last few frames' images are kept).
    """

    def __init__(
        self,
        config: PipelineConfig,
        rig: Rig,
        groundtruth: GroundTruthFn | None = None,
        state: TemporalState | None = None,
        read_frame: ReadFrame | None = None,
    ) -> None:
        if not config.temporal_stage:
            raise ValueError(f"configuration {config.name!r} has no temporal stage")
        if config.textured and read_frame is None:
            raise ValueError(f"configuration {config.name!r} adapts texture and needs the sequence's images")
        self.config = config
        self.rig = rig
        self.groundtruth = groundtruth
        self.motion = config.motion.at_fps(float(rig.fps)) if rig.fps else config.motion
        self.measurer = measurer_for(config)
        self.state = state if state is not None else TemporalState()
        self.read_frame = read_frame
        self.grid = texel_grid(self.measurer.body, *config.texture.texels) if config.textured else None
        self._images: dict[int, dict[str, NDArray[np.uint8]]] = {}

    def images(self, index: int) -> dict[str, NDArray[np.uint8]]:
        """A frame's images (camera name to image), the last ``texture.remembered + 1`` frames read kept."""
        if index not in self._images:
            if self.read_frame is None:
                raise ValueError("this stage was given no images")
            read = self.read_frame
            self._images[index] = {name: np.asarray(read(name, index)) for name in self.rig.names}
            while len(self._images) > self.config.texture.remembered + 1:
                del self._images[min(self._images)]
        return self._images[index]

    def step(self, observation: FrameObservation) -> TemporalStep:
        """The next frame's on-line answers, and the answers of earlier frames that are now smoothed."""
        truth = self.groundtruth(observation.index) if self.groundtruth is not None else None
        images = self.images if self.config.textured else None
        self.state, out = temporal_step(
            self.state, observation, self.config, self.rig, self.motion, self.measurer, truth, images, self.grid
        )
        return out

    def finish(self) -> tuple[PersonAnswer, ...]:
        """The smoothed answers of the frames still in the window at the end of the sequence."""
        self.state, out = temporal_finish(self.state)
        return out


class SingleFrameStage:
    """``single``'s stage 2 (:class:`~services.pipeline.stages.TrajectoryStage`) with the temporal stage's interface."""

    def __init__(
        self, config: PipelineConfig, groundtruth: GroundTruthFn | None = None, state: TrajectoryState | None = None
    ) -> None:
        self.inner = TrajectoryStage(config, groundtruth, state)

    @property
    def state(self) -> TrajectoryState:
        return self.inner.state

    def step(self, observation: FrameObservation) -> TemporalStep:
        return TemporalStep(self.inner.step(observation), ())

    def finish(self) -> tuple[PersonAnswer, ...]:
        return ()


def stage_two(
    config: PipelineConfig,
    rig: Rig,
    groundtruth: GroundTruthFn | None = None,
    state: TrajectoryState | TemporalState | PapfState | None = None,
    true_poses: TruePosesFn | None = None,
    read_frame: ReadFrame | None = None,
) -> SingleFrameStage | TemporalStage | PapfStage:
    """Stage 2 of ``config``: the List Viterbi for the temporal configurations, the particle filter for
    ``papf`` (it needs ``true_poses``, the sequence's ``groundtruth_angles.json``), else the single-frame choice.

    ``read_frame`` (``(camera, index) -> image`` of the stored sequence) is needed by ``st-det-pred``."""
    if config.particle_filter:
        if state is not None and not isinstance(state, PapfState):
            raise ValueError("the particle filter resumes only from its own checkpoint")
        return PapfStage(config, rig, true_poses, groundtruth, state)
    if config.temporal_stage:
        if state is not None and not isinstance(state, TemporalState):
            raise ValueError("a temporal configuration resumes only from a temporal checkpoint")
        return TemporalStage(config, rig, groundtruth, state, read_frame)
    if state is not None and not isinstance(state, TrajectoryState):
        raise ValueError("the single-frame configuration resumes only from its own checkpoint")
    return SingleFrameStage(config, groundtruth, state)


def with_smoothed(
    answers: list[PersonAnswer], smoothed: tuple[PersonAnswer, ...] | list[PersonAnswer]
) -> list[PersonAnswer]:
    """``answers`` with each one that has a smoothed version replaced by it (keyed by frame and person)."""
    by_key = {(a.frame_index, a.person_id): a for a in smoothed}
    return [by_key.get((a.frame_index, a.person_id), a) for a in answers]


def prediction_counts(stage: SingleFrameStage | TemporalStage | PapfStage) -> dict[str, int] | None:
    """The predictions a stage made and what became of them (None without predictions)."""
    if not isinstance(stage, TemporalStage) or not stage.config.predicts:
        return None
    return asdict(stage.state.predictions)
