"""Collecting verification's training data from sequences (``posetrellis fit likelihoods``).

For every sampled frame of a training sequence: pre-processing as the pipeline runs it, then for each
person matched to a true pose (``groundtruth_angles.json``; one to one within ``match_radius_m``, by
:func:`services.pipeline.evaluate.match_people`) the per-camera shape distances of the true
pose (rendered with the estimation model's body, as verification sees the correct hypothesis), per
part, and the texture distance of the true pose under a texture acquired ``texture_lag`` frames
earlier from the true pose then. With a library, the candidates' distances too, for choosing the
clustering threshold.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import forward_kinematics, joint_distance
from services.hypotheses import Library, generate_candidates
from services.io.files import FormatError
from services.io.sequence import open_sequence, read_true_poses
from services.pipeline.config import PipelineConfig
from services.pipeline.evaluate import match_people
from services.pipeline.frames import sequence_backgrounds, sequence_frames
from services.verify import GROUPS, Measurer, acquire_texture, leader_clusters, observe
from services.verify.fit import TrainingSamples

FloatArray = NDArray[np.float64]
CV_BLOCK_FRAMES = 10
"""Cross-validation groups: a sequence's frames in blocks of this many (neighbouring frames are alike)."""


@dataclass
class CandidateDistances:
    """One person-frame's candidates, measured (for the clustering threshold)."""

    group: str
    views: FloatArray
    error_cm: FloatArray
    labels: NDArray[np.int64]
    leaders: NDArray[np.int64]


@dataclass
class Collected:
    samples: TrainingSamples = field(default_factory=TrainingSamples)
    candidates: list[CandidateDistances] = field(default_factory=list)
    person_frames: int = 0
    frames: int = 0
    sequences: list[str] = field(default_factory=list)


def collect(
    path: str | Path,
    config: PipelineConfig,
    library: Library | None,
    out: Collected,
    frames: int | None = None,
    stride: int = 3,
    texture_lag: int = 5,
    match_radius_m: float = 0.5,
    progress: Callable[[int], None] | None = None,
) -> None:
    """Add one sequence's samples to ``out``."""
    if stride < 1 or texture_lag < 1:
        raise ValueError(f"stride and texture_lag must be at least 1, got {stride} and {texture_lag}")
    truth = read_true_poses(path)
    if truth is None:
        raise FormatError(f"{path}: no groundtruth_angles.json (the true poses are needed to fit likelihoods)")
    measurer = Measurer(config.verify)
    name = Path(path).name
    out.sequences.append(name)
    with open_sequence(path) as seq:
        indices = list(seq.indices[:frames] if frames else seq.indices)
        sampled = set(indices[texture_lag::stride])
        for frame in sequence_frames(seq, config.preprocess, indices, keep=sampled, progress=progress):
            fp = frame.preprocess
            out.frames += 1
            people = truth.people(fp.index)
            earlier = truth.people(fp.index - texture_lag)
            images = {c: seq.read_frame(c, fp.index) for c in seq.cameras}
            before = None
            cands: dict[int, Any] | None = None
            pids = sorted(people)
            detected = np.array([p.position for p in fp.people]).reshape(-1, 3)
            true_roots = np.array([people[i][1] for i in pids]).reshape(-1, 3)
            for k, j in match_people(detected, true_roots, match_radius_m):
                person, pid = fp.people[k], pids[j]
                angles, root = people[pid]
                obs = observe(fp, person.id, seq.rig, config.verify, images)
                if not obs:
                    continue
                out.person_frames += 1
                d = measurer.measure(obs, angles[None], root[None])
                out.samples.shape.extend(float(x) for x in d.views[0] if np.isfinite(x))
                for part, g in enumerate(GROUPS):
                    out.samples.parts[g].extend(float(x) for x in d.parts[0, :, part] if np.isfinite(x))
                if pid in earlier:
                    if before is None:
                        before = [seq.read_frame(c, fp.index - texture_lag) for c in seq.cameras]
                    tex = acquire_texture(measurer, list(seq.rig.cameras), before, *earlier[pid])
                    dt = measurer.measure(obs, angles[None], root[None], tex)
                    if dt.texture is not None:
                        out.samples.texture.extend(float(x) for x in dt.texture[0] if np.isfinite(x))
                if library is not None:
                    if cands is None:
                        cands = generate_candidates(fp, seq.rig, library, config.hypotheses)
                    c = cands.get(person.id)
                    if c is not None and len(c):
                        # cross-validation folds are made of blocks of frames, so that one sequence suffices
                        group = f"{name}:{fp.index // CV_BLOCK_FRAMES}"
                        out.candidates.append(_measure_candidates(c, config, measurer, obs, angles, root, group))


def _measure_candidates(
    c: Any,
    config: PipelineConfig,
    measurer: Measurer,
    obs: Any,
    angles: FloatArray,
    root: FloatArray,
    name: str,
) -> CandidateDistances:
    n = min(len(c), config.verify.max_hypotheses)
    P, X = c.poses[:n], c.roots[:n]
    joints = forward_kinematics(P, X)
    d = measurer.measure(obs, P, X)
    labels, leaders = leader_clusters(joints, config.verify.cluster_radius_m)
    err = joint_distance(joints, forward_kinematics(angles, root)[0]) * 100.0
    return CandidateDistances(name, d.views, err, labels, leaders)


def collect_trajectory_texture(
    path: str | Path,
    config: PipelineConfig,
    library: Library,
    out: list[float],
    frames: int | None = None,
    match_radius_m: float = 0.5,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Add one training sequence's texture distances of the true pose under the textures adapted along the
    estimated trajectories (``st-det-pred``'s stage 2 over stage 1's detections), one per camera.

    Each frame, before the stage adapts it, each track's texture measures ``D_t`` of the true pose of the
    person its track matches (by root, within ``match_radius_m``). Returns the person-frames measured.
    """
    from services.pipeline.config import job_chunks
    from services.pipeline.stages import detect_chunk
    from services.pipeline.temporal import TemporalStage, track_texture_model
    from services.verify import observations

    if not config.textured:
        raise ValueError(f"configuration {config.name!r} adapts no texture")
    truth = read_true_poses(path)
    if truth is None:
        raise FormatError(f"{path}: no groundtruth_angles.json (the true poses are needed to fit likelihoods)")
    measured = 0
    with open_sequence(path) as seq:
        wanted = set(seq.indices[:frames] if frames else seq.indices)
        backgrounds = sequence_backgrounds(seq)
        stage = TemporalStage(config, seq.rig, None, None, seq.read_frame)
        for chunk in job_chunks(seq.indices, config):
            chunk = [i for i in chunk if i in wanted]
            if not chunk:
                continue
            for ob in detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, backgrounds, library):
                before = {t.id: t.texture for t in stage.state.tracks if t.texture is not None}
                stage.step(ob)
                people = truth.people(ob.index)
                pids = sorted(people)
                true_roots = np.array([people[i][1] for i in pids]).reshape(-1, 3)
                for t in stage.state.tracks:
                    if t.last_seen != ob.index or stage.grid is None:
                        continue
                    model = track_texture_model(before.get(t.id), stage.grid, config)
                    person = next((p for p in ob.people if np.array_equal(p.position, t.root)), None)
                    if model is None or person is None or person.evidence is None:
                        continue
                    pairs = match_people(t.root[None], true_roots, match_radius_m)
                    if not pairs:
                        continue
                    angles, root = people[pids[pairs[0][1]]]
                    obs = observations(person.evidence, seq.rig, config.verify, stage.images(ob.index))
                    d = stage.measurer.measure(obs, angles[None], root[None], model, shape=False)
                    if d.texture is not None:
                        out.extend(float(x) for x in d.texture[0] if np.isfinite(x))
                        measured += 1
            if progress is not None:
                progress(len(chunk))
    return measured
