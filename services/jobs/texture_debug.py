"""The adapted textures of a finished ``st-det-pred`` job, for ``posetrellis run --debug-dir``.

Stage 2 is deterministic given the stored observations and the sequence, so the textures are recovered
by running it again here over the job's stored records (nothing extra is stored by the workers), keeping
each track's texture and answer at a few frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.io.sequence import load_sequence
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import Job, SequenceRecord
from services.pipeline.config import PipelineConfig
from services.pipeline.temporal import TemporalStage
from services.settings import Settings
from services.texture.adapt import TrackTexture
from services.texture.texels import TexelGrid


@dataclass(frozen=True, eq=False)
class TextureSnapshot:
    """One track's texture after one frame, and its on-line answer there."""

    frame: int
    person_id: int
    texture: TrackTexture
    pose: NDArray[np.float64] | None
    root: NDArray[np.float64]


def job_textures(settings: Settings, job_id: int, moments: int = 6) -> tuple[TexelGrid, list[TextureSnapshot]]:
    """Each track's texture at ``moments`` frames spread over the job's sequence (its last frame included).

    Raises
    ------
    ValueError
        If the job does not exist, is not done, or is not a textured configuration.
    """
    with transaction(settings.database_url) as s:
        job = s.get(Job, job_id)
        if job is None or job.status != "done":
            raise ValueError(f"job {job_id} is not a finished job")
        rec = s.get(SequenceRecord, job.sequence_id)
        if rec is None:
            raise ValueError(f"the sequence of job {job_id} is gone")
        config = PipelineConfig.from_dict(dict(job.config))
        path = rec.storage_path
        observations = repo.observations(s, job_id)
    if not config.textured:
        raise ValueError(f"job {job_id} ran {config.name!r}, which adapts no texture")
    seq = load_sequence(path)
    stage = TemporalStage(config, seq.rig, None, None, seq.read_frame)
    if stage.grid is None:
        raise ValueError("the stage has no texels")
    frames = [o.index for o in observations]
    picks = {frames[int(k)] for k in np.linspace(0, len(frames) - 1, max(moments, 1)).round()} if frames else set()
    out = []
    for ob in observations:
        step = stage.step(ob)
        if ob.index not in picks:
            continue
        answers = {a.person_id: a for a in step.frame.answers}
        for t in stage.state.tracks:
            if t.texture is None or t.id not in answers:
                continue
            a = answers[t.id]
            out.append(TextureSnapshot(ob.index, t.id, t.texture, a.online.angles, a.online.root))
    return stage.grid, out
