"""Estimation configurations: every compute parameter, typed, stored with each job's result.

The configurations of the paper's Table 1 are named here:

``single``
    single-frame recovery: the best verified detection per person and frame, no temporal integration
    (the baseline row; results stored before the temporal stage under the name ``s-det`` read back as this);
``s-det``
    the paper's "S, det. only": the List Viterbi's best trajectory over the detections, shape only;
``s-det-pred``
    the same with predictions fed back into verification (Eq. 11);
``st-det-pred``
    detections plus predictions, shape and texture;
``papf``
    the partitioned annealed particle filter baseline (:mod:`services.baselines.papf`): stage 1 is the
    pre-processing and the evidence only (no library), stage 2 the filter per person.

Which stages a configuration runs today is :data:`AVAILABLE_STAGES`; a configuration whose
stages do not exist yet is refused with a message that says so.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from services.baselines.papf import PapfConfig
from services.hypotheses.config import HypothesisConfig
from services.io.likelihoods import read_likelihoods
from services.io.motion_model import load_motion_model
from services.preprocess.config import PreprocessConfig
from services.preprocess.pipeline import chunk_bounds as preprocess_chunk_bounds
from services.temporal.config import TemporalConfig
from services.temporal.motion import MotionModel
from services.texture.config import TextureConfig
from services.validation import ConfigError, check_fields, from_mapping, need, to_mapping
from services.verify.config import VerifyConfig
from services.verify.likelihood import Likelihoods

CONFIG_NAMES: tuple[str, ...] = ("single", "s-det", "s-det-pred", "st-det-pred", "papf")

TEMPORAL_NAMES: tuple[str, ...] = ("s-det", "s-det-pred", "st-det-pred")
"""The configurations whose stage 2 is the List Viterbi (they need a library and the motion model)."""

AVAILABLE_STAGES: tuple[str, ...] = (
    "preprocess",
    "hypotheses",
    "verify",
    "track",
    "temporal",
    "predictions",
    "texture",
    "papf",
)
"""Pipeline stages implemented so far, in order; later stages (temporal, texture) plug in
between without changing the task graph. ``hypotheses`` and ``verify`` run when a library is configured."""

_NEEDS: dict[str, tuple[str, ...]] = {
    "single": ("preprocess", "hypotheses", "verify", "track"),
    "s-det": ("preprocess", "hypotheses", "verify", "temporal"),
    "s-det-pred": ("preprocess", "hypotheses", "verify", "temporal", "predictions"),
    "st-det-pred": ("preprocess", "hypotheses", "verify", "temporal", "predictions", "texture"),
    "papf": ("preprocess", "papf"),
}


@dataclass(frozen=True)
class TrackConfig:
    """Association of people across frames (person ids stay the same along a track)."""

    _config_prefix: ClassVar[str] = "track"

    max_step_m: float = 0.6
    """Largest move of a person's root between consecutive frames that still continues a track."""

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, self.max_step_m > 0, "max_step_m", "positive")

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> TrackConfig:
        return from_mapping(cls, d)


@dataclass(frozen=True)
class LibraryRef:
    """Which exemplar library a job uses: where it is and its content hash (checked by the workers)."""

    path: str
    content_hash: str


@dataclass(frozen=True)
class PipelineConfig:
    """A job's full configuration: every compute parameter, stored whole with the job and its result.

    Build one with :func:`job_config` (defaults plus overrides); the CLI, the API and the workers all
    do, and the workers read it back from the job with :meth:`from_dict`.

    Parameters
    ----------
    name : str
        One of :data:`CONFIG_NAMES`.
    seed : int
        Seed of every random choice in the pipeline.
    preprocess : PreprocessConfig
        Its ``chunk_frames`` is the job's chunk size (:attr:`chunk_size`), the one place it is set.
    """

    _config_prefix: ClassVar[str] = ""

    name: str = "single"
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
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    """The List Viterbi and the predictions (used by the temporal configurations)."""
    motion: MotionModel = field(default_factory=load_motion_model)
    """The motion model (``posetrellis fit motion``, Eq. 10); default the packaged fit, stored in full."""
    papf: PapfConfig = field(default_factory=PapfConfig)
    """The particle filter baseline (used by ``papf``)."""
    texture: TextureConfig = field(default_factory=TextureConfig)
    """Texture adaptation (used by ``st-det-pred``)."""

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, self.name in CONFIG_NAMES, "name", f"one of {', '.join(CONFIG_NAMES)}")
        need(self, self.keep_candidates >= 1, "keep_candidates", "a positive integer")
        need(self, self.seed >= 0, "seed", "a non-negative integer")
        need(
            self,
            (self.library is None) == (self.library_hash is None),
            "library_hash",
            "given exactly when library is (the workers check the library against it)",
        )
        if self.hypotheses.scale_source == "preprocess":
            # hypothesis generation reads the pre-processing's scale: both must describe the same one
            if self.preprocess.scale_mode != "pixels_per_metre":
                raise ConfigError(
                    "hypotheses.scale_source 'preprocess' needs preprocess.scale_mode 'pixels_per_metre', got "
                    f"{self.preprocess.scale_mode!r}; set hypotheses.scale_source to 'geometry' instead"
                )
            if self.hypotheses.preprocess_pixels_per_metre != self.preprocess.target_pixels_per_metre:
                raise ConfigError(
                    "hypotheses.preprocess_pixels_per_metre "
                    f"({self.hypotheses.preprocess_pixels_per_metre:g}) must equal "
                    f"preprocess.target_pixels_per_metre ({self.preprocess.target_pixels_per_metre:g})"
                )

    @property
    def chunk_size(self) -> int:
        """Frames per per-frame task: ``preprocess.chunk_frames`` (the background model warms up per chunk)."""
        return self.preprocess.chunk_frames

    @property
    def stages(self) -> tuple[str, ...]:
        """The stages this configuration runs (``hypotheses`` only with a library)."""
        return tuple(
            s
            for s in _NEEDS[self.name]
            if s in AVAILABLE_STAGES and (s not in ("hypotheses", "verify") or self.library is not None)
        )

    @property
    def temporal_stage(self) -> bool:
        """Whether stage 2 is the List Viterbi (the temporal configurations)."""
        return "temporal" in _NEEDS[self.name]

    @property
    def predicts(self) -> bool:
        """Whether predictions are fed back into verification (the ``-pred`` configurations)."""
        return "predictions" in _NEEDS[self.name] and self.temporal.predictions > 0

    @property
    def particle_filter(self) -> bool:
        """Whether stage 2 is the particle filter baseline (``papf``; stage 1 keeps the evidence without a library)."""
        return "papf" in _NEEDS[self.name]

    @property
    def textured(self) -> bool:
        """Whether texture is adapted and verified against (``st-det-pred``)."""
        return "texture" in _NEEDS[self.name] and self.texture.adapt_texture

    def check_available(self) -> None:
        """Raise ``ValueError`` if this configuration needs stages that do not exist yet, or a library it lacks."""
        missing = [s for s in _NEEDS[self.name] if s not in AVAILABLE_STAGES]
        if missing:
            ready = ", ".join(n for n in CONFIG_NAMES if all(s in AVAILABLE_STAGES for s in _NEEDS[n]))
            raise ValueError(
                f"configuration {self.name!r} needs the {', '.join(missing)} stage(s), which are not available yet; "
                f"available now: {ready}"
            )
        if self.temporal_stage and self.library is None:
            raise ValueError(
                f"configuration {self.name!r} chooses among verified hypotheses over time and needs an exemplar "
                "library (--library; build one with `posetrellis library build`)"
            )
        if self.particle_filter and self.library is not None:
            raise ValueError(
                f"configuration {self.name!r} samples its poses itself and uses no exemplar library; "
                "leave out --library"
            )

    def to_dict(self) -> dict[str, Any]:
        """The stored form: every parameter, the fitted likelihoods in full, and (for readers) the stages run."""
        d = to_mapping(self)
        d["likelihoods"] = self.likelihoods.to_dict()
        d["motion"] = self.motion.to_dict()
        d["stages"] = list(self.stages)
        return d

    @classmethod
    def from_dict(cls, d: Any) -> PipelineConfig:
        """Rebuild a stored configuration (:meth:`to_dict`); ``stages`` is derived and ignored.

        Documents written before the chunk size had one field carry a top-level ``chunk_size`` equal to
        ``preprocess.chunk_frames``; it is accepted when it agrees. Documents written before the
        temporal stage (no ``temporal`` group) named the single-frame configuration ``s-det``; they
        read back as ``single``, which is what they computed.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"a configuration must be a JSON object, got {type(d).__name__}")
        doc = {k: v for k, v in d.items() if k not in ("stages", "chunk_size")}
        if "temporal" not in d and d.get("name") == "s-det":
            doc["name"] = "single"
        if "chunk_size" in d:
            pre = dict(doc.get("preprocess") or {})
            if pre.setdefault("chunk_frames", d["chunk_size"]) != d["chunk_size"]:
                raise ConfigError(
                    f"chunk_size ({d['chunk_size']!r}) disagrees with preprocess.chunk_frames ({pre['chunk_frames']!r})"
                )
            doc["preprocess"] = pre
        return from_mapping(
            cls, doc, converters={"likelihoods": Likelihoods.from_dict, "motion": MotionModel.from_dict}
        )


OVERRIDABLE: tuple[str, ...] = (
    "preprocess",
    "track",
    "hypotheses",
    "keep_candidates",
    "verify",
    "temporal",
    "papf",
    "texture",
)
"""Top-level keys of a configuration that :func:`job_config` overrides may set (nested objects merge)."""


def _merge(base: Mapping[str, Any], over: Mapping[str, Any], where: str) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping):
            if not isinstance(out.get(key, {}), Mapping):
                raise ConfigError(f"{where}{key} is not a group of parameters; got an object for it")
            out[key] = _merge(out.get(key, {}), value, f"{where}{key}.")
        else:
            out[key] = value
    return out


def job_config(
    name: str = "single",
    overrides: Mapping[str, Any] | None = None,
    *,
    seed: int | None = None,
    chunk_size: int | None = None,
    library: LibraryRef | None = None,
    likelihoods: Likelihoods | None = None,
    motion: MotionModel | None = None,
) -> PipelineConfig:
    """A job's full configuration from the defaults plus overrides: the one way every caller builds it.

    Parameters
    ----------
    name : str
        One of :data:`CONFIG_NAMES`.
    overrides : mapping, optional
        Parameters to change, nested as in :meth:`PipelineConfig.to_dict` (for example
        ``{"verify": {"keep": 30}, "preprocess": {"warmup_frames": 10}}``); only the keys of
        :data:`OVERRIDABLE`. Unknown keys and invalid values are refused, naming the field.
    seed, chunk_size : int, optional
        The job's seed and chunk size (``preprocess.chunk_frames``).
    library : LibraryRef, optional
        The exemplar library (its path and content hash); None: people only.
    likelihoods : Likelihoods, optional
        A fit other than the packaged one. Its cross-validated clustering threshold
        (``expand_margin``) becomes ``verify.expand_margin`` and its adaptation threshold
        (``adapt_quantile``) ``texture.adapt_quantile``, unless the overrides set them.

    Raises
    ------
    ConfigError
        On an unknown configuration name or key, or an invalid value; the message names the field.
    """
    if name not in CONFIG_NAMES:
        raise ConfigError(f"unknown configuration {name!r}; expected one of {', '.join(CONFIG_NAMES)}")
    over = dict(overrides or {})
    unknown = sorted(set(over) - set(OVERRIDABLE))
    if unknown:
        raise ConfigError(
            f"unknown configuration parameter(s): {', '.join(unknown)}; overrides may set {', '.join(OVERRIDABLE)}"
        )
    for key in ("preprocess", "track", "hypotheses", "verify", "temporal", "papf", "texture"):
        if key in over and not isinstance(over[key], Mapping):
            raise ConfigError(f"{key} must be an object of parameters, got {over[key]!r}")
    if chunk_size is not None:
        over = _merge(over, {"preprocess": {"chunk_frames": chunk_size}}, "")
    lik = likelihoods if likelihoods is not None else read_likelihoods()
    if lik.expand_margin is not None and "expand_margin" not in over.get("verify", {}):
        over = _merge(over, {"verify": {"expand_margin": lik.expand_margin}}, "")
    if lik.adapt_quantile is not None and "adapt_quantile" not in over.get("texture", {}):
        # texture adaptation's threshold is recorded with the fit of the per-part gammas it applies to
        over = _merge(over, {"texture": {"adapt_quantile": lik.adapt_quantile}}, "")
    ppm = over.get("preprocess", {}).get("target_pixels_per_metre")
    if ppm is not None and "preprocess_pixels_per_metre" not in over.get("hypotheses", {}):
        # the scale hypothesis generation assumes follows the pre-processing's unless set apart
        over = _merge(over, {"hypotheses": {"preprocess_pixels_per_metre": ppm}}, "")
    doc: dict[str, Any] = _merge({"name": name}, over, "")
    doc["likelihoods"] = lik
    doc["motion"] = motion if motion is not None else load_motion_model()
    if name in TEMPORAL_NAMES and "keep" not in over.get("verify", {}):
        # the trellis holds every verified hypothesis, not only the few a single-frame answer needs
        doc["verify"] = _merge(
            doc.get("verify", {}), {"keep": int(doc.get("verify", {}).get("max_hypotheses", 300))}, "verify."
        )
    if seed is not None:
        doc["seed"] = seed
    if library is not None:
        doc["library"], doc["library_hash"] = library.path, library.content_hash
    return from_mapping(PipelineConfig, doc, converters={"likelihoods": lambda v: v, "motion": lambda v: v})


def job_chunks(indices: Sequence[int], config: PipelineConfig) -> list[list[int]]:
    """The job's chunks: exactly the pre-processing's (:func:`services.preprocess.chunk_bounds`), whose
    background models are warmed up per chunk, so that stage 1's tasks and the warm-up agree."""
    return preprocess_chunk_bounds(indices, config.preprocess)
