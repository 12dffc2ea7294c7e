"""Run a configuration on an opened sequence without any queue (the reference the job system must match)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from services.hypotheses import Library
from services.io.sequence import Sequence, read_true_poses
from services.pipeline.config import PipelineConfig, job_chunks
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.papf import NO_TRUE_POSES
from services.pipeline.records import FrameObservation
from services.pipeline.result import build_result
from services.pipeline.stages import detect_chunk
from services.pipeline.temporal import prediction_counts, stage_two, with_smoothed


def run_direct(
    seq: Sequence,
    config: PipelineConfig,
    progress: Callable[[int], None] | None = None,
    library: Library | None = None,
) -> dict[str, Any]:
    """Both stages in this process, chunk by chunk then frame by frame; returns the result document.

    ``library`` is the loaded library that ``config.library`` names (None without one).
    """
    config.check_available()
    true = read_true_poses(seq.root) if config.particle_filter else None
    if config.particle_filter and true is None:
        raise ValueError(NO_TRUE_POSES)
    backgrounds = sequence_backgrounds(seq)
    observations: list[FrameObservation] = []
    for chunk in job_chunks(seq.indices, config):
        observations.extend(detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, backgrounds, library))
        if progress is not None:
            progress(len(chunk))
    gt = seq.groundtruth
    stage = stage_two(
        config,
        seq.rig,
        gt.people if gt is not None else None,
        true_poses=true.people if true is not None else None,
        read_frame=seq.read_frame,
    )
    steps = [stage.step(obs) for obs in sorted(observations, key=lambda o: o.index)]
    smoothed = [a for st in steps for a in st.smoothed] + list(stage.finish())
    frames = [st.frame for st in steps]
    answers = with_smoothed([a for f in frames for a in f.answers], smoothed)
    evaluations = None if gt is None else [f.evaluation for f in frames if f.evaluation is not None]
    seconds = sum(o.seconds for o in observations) + sum(a.seconds for a in answers)
    return build_result(
        answers,
        evaluations,
        seq.indices,
        config.to_dict(),
        {"cameras": seq.cameras, "frames": seq.n_frames},
        seconds,
        predictions=prediction_counts(stage),
    )
