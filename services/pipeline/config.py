"""Estimation configurations: every compute parameter, typed, stored with each job's result.

The four configurations of the paper's Table 1 are named here:

``s-det``
    single-frame recovery: detections only, the best verified hypothesis per person and frame;
``s-det-pred``
    detections plus predictions from the trajectories (shape only);
``st-det-pred``
    detections plus predictions, shape and texture;
``papf``
    the partitioned annealed particle filter baseline.

Which stages a configuration runs today is :data:`AVAILABLE_STAGES`; a configuration whose
stages do not exist yet is refused with a message that says so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from services.hypotheses.config import HypothesisConfig
from services.io.likelihoods import read_likelihoods
from services.preprocess.config import PreprocessConfig
from services.preprocess.pipeline import chunk_bounds as preprocess_chunk_bounds
from services.verify.config import VerifyConfig
from services.verify.likelihood import Likelihoods

CONFIG_NAMES: tuple[str, ...] = ("s-det", "s-det-pred", "st-det-pred", "papf")

AVAILABLE_STAGES: tuple[str, ...] = ("preprocess", "hypotheses", "verify", "track")
"""Pipeline stages implemented so far, in order; later stages (temporal, texture) plug in
between without changing the task graph. ``hypotheses`` and ``verify`` run when a library is configured."""

_NEEDS: dict[str, tuple[str, ...]] = {
    "s-det": ("preprocess", "hypotheses", "verify", "track"),
    "s-det-pred": ("preprocess", "hypotheses", "verify", "temporal"),
    "st-det-pred": ("preprocess", "hypotheses", "verify", "temporal", "texture"),
    "papf": ("preprocess", "papf"),
}


@dataclass(frozen=True)
class TrackConfig:
    """Association of people across frames (person ids stay the same along a track)."""

    max_step_m: float = 0.6
    """Largest move of a person's root between consecutive frames that still continues a track."""

    def __post_init__(self) -> None:
        if not self.max_step_m > 0:
            raise ValueError(f"track.max_step_m must be positive, got {self.max_step_m!r}")


@dataclass(frozen=True)
class PipelineConfig:
    """A full estimation configuration.

    Parameters
    ----------
    name : str
        One of :data:`CONFIG_NAMES`.
    chunk_size : int
        Frames per per-frame task. Part of the configuration (not of the deployment) because the
        background model is warmed up per chunk: the same chunking gives the same result on one
        worker or many.
    seed : int
        Seed of every random choice in the pipeline.
    """

    name: str = "s-det"
    chunk_size: int = 25
    seed: int = 0
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    hypotheses: HypothesisConfig = field(default_factory=HypothesisConfig)
    library: str | None = None
    """Path of the exemplar library (``posetrellis library build``); None: no hypothesis stage (people only)."""
    library_hash: str | None = None
    """Content hash of that library, recorded so that each result says which library made it."""
    keep_candidates: int = 20
    """Candidates per person and frame kept in the stage-1 output (the best by matching score)."""
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    likelihoods: Likelihoods = field(default_factory=read_likelihoods)
    """The fitted likelihoods (``posetrellis fit likelihoods``); default the packaged fit.
    Stored in full with the result."""

    def __post_init__(self) -> None:
        if self.name not in CONFIG_NAMES:
            raise ValueError(f"unknown configuration {self.name!r}; expected one of {', '.join(CONFIG_NAMES)}")
        if isinstance(self.chunk_size, bool) or not isinstance(self.chunk_size, int) or self.chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive integer, got {self.chunk_size!r}")
        if (
            isinstance(self.keep_candidates, bool)
            or not isinstance(self.keep_candidates, int)
            or self.keep_candidates < 1
        ):
            raise ValueError(f"keep_candidates must be a positive integer, got {self.keep_candidates!r}")
        if self.preprocess.chunk_frames != self.chunk_size:
            # one knob: the job's chunks are the pre-processing's chunks (warm-up per chunk)
            object.__setattr__(self, "preprocess", replace(self.preprocess, chunk_frames=self.chunk_size))

    @property
    def stages(self) -> tuple[str, ...]:
        """The stages this configuration runs (``hypotheses`` only with a library)."""
        return tuple(
            s
            for s in _NEEDS[self.name]
            if s in AVAILABLE_STAGES and (s not in ("hypotheses", "verify") or self.library is not None)
        )

    def check_available(self) -> None:
        """Raise ``ValueError`` if this configuration needs stages that do not exist yet."""
        missing = [s for s in _NEEDS[self.name] if s not in AVAILABLE_STAGES]
        if missing:
            raise ValueError(
                f"configuration {self.name!r} needs the {', '.join(missing)} stage(s), which are not available yet; "
                f"available now: s-det (stages: {', '.join(_NEEDS['s-det'])})"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "chunk_size": self.chunk_size,
            "seed": self.seed,
            "preprocess": self.preprocess.to_dict(),
            "track": asdict(self.track),
            "hypotheses": self.hypotheses.to_dict(),
            "library": self.library,
            "library_hash": self.library_hash,
            "keep_candidates": self.keep_candidates,
            "verify": self.verify.to_dict(),
            "likelihoods": self.likelihoods.to_dict(),
            "stages": list(self.stages),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PipelineConfig:
        known = {f.name for f in fields(TrackConfig)}
        unknown = set(d.get("track", {})) - known
        if unknown:
            raise ValueError(f"unknown track parameters: {', '.join(sorted(unknown))}")
        return cls(
            name=d.get("name", "s-det"),
            chunk_size=d.get("chunk_size", 10),
            seed=d.get("seed", 0),
            preprocess=PreprocessConfig.from_dict(d.get("preprocess", {})),
            track=TrackConfig(**d.get("track", {})),
            hypotheses=HypothesisConfig.from_dict(d.get("hypotheses", {})),
            library=d.get("library"),
            library_hash=d.get("library_hash"),
            keep_candidates=d.get("keep_candidates", 20),
            verify=VerifyConfig.from_dict(d.get("verify", {})),
            likelihoods=Likelihoods.from_dict(d["likelihoods"]) if "likelihoods" in d else read_likelihoods(),
        )


def job_chunks(indices: Sequence[int], config: PipelineConfig) -> list[list[int]]:
    """The job's chunks: exactly the pre-processing's (:func:`services.preprocess.chunk_bounds`), whose
    background models are warmed up per chunk, so that stage 1's tasks and the warm-up agree."""
    return preprocess_chunk_bounds(indices, config.preprocess)
