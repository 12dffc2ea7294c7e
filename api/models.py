"""Request and response models of the HTTP API (``/v1``): every route answers one of these.

Request bodies refuse unknown fields and take values as they are (``strict``: ``true`` is not 1,
``"3"`` is not 3). Ids are 32-bit (an id outside ``1 .. 2^31 - 1`` is a 422, never a database error).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_serializer

from services.pipeline.config import CONFIG_NAMES

MAX_ID = 2**31 - 1
Id = Annotated[int, Field(ge=1, le=MAX_ID, description="an id (1 .. 2^31 - 1)")]
TRACK_ONLY = "track-only"
"""The configuration that runs without a library (people and roots only, ``joints`` null), by request only."""
JOB_CONFIGS: tuple[str, ...] = (*CONFIG_NAMES, TRACK_ONLY)
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


def utc(value: datetime | None) -> datetime | None:
    """A timezone-aware UTC datetime (SQLite hands back naive ones, stored as UTC)."""
    if value is None:
        return None
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    @field_serializer("*", when_used="json", check_fields=False)
    def _aware(self, value: Any) -> Any:
        return utc(value) if isinstance(value, datetime) else value


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Error(BaseModel):
    """Every error: what went wrong and what to do about it."""

    detail: str | list[dict[str, Any]] = Field(
        description="a sentence a person can act on (a list of field errors for a malformed request)"
    )


# -- health ---------------------------------------------------------------------------------------------
class Component(_Out):
    ok: bool
    detail: str | None = Field(default=None, description="why it is down")


class Health(_Out):
    status: Literal["ok", "unavailable"]
    database: Component
    broker: Component
    workers: dict[str, int] = Field(description="workers consuming each queue (0 where none)")


# -- sequences ------------------------------------------------------------------------------------------
class SequenceOut(_Out):
    id: int
    name: str
    content_hash: str
    cameras: list[str]
    frames: int
    fps: float
    has_groundtruth: bool
    size_bytes: int
    created_at: datetime


class SequencePage(_Out):
    items: list[SequenceOut]
    next_cursor: str | None = Field(description="pass as ?cursor= for the next page; null on the last page")


# -- libraries ------------------------------------------------------------------------------------------
class LibraryOut(_Out):
    name: str
    preset: str | None
    content_hash: str
    poses: int
    exemplars: int
    default: bool = Field(description="whether jobs that name no library get this one")
    created_at: datetime


class LibraryList(_Out):
    items: list[LibraryOut]


# -- jobs -----------------------------------------------------------------------------------------------
class JobCreate(_In):
    sequence_id: Id
    config: Literal[JOB_CONFIGS] = Field(  # type: ignore[valid-type]
        description=f"one of {', '.join(JOB_CONFIGS)}; '{TRACK_ONLY}' runs without a library (no joints)"
    )
    overrides: dict[str, Any] = Field(
        default_factory=dict, description='parameters to change, e.g. {"verify": {"keep": 30}}'
    )
    library: str | None = Field(
        default=None, min_length=1, max_length=100, description="a registered library's name; default the server's"
    )
    chunk_size: int | None = Field(default=None, ge=1, le=100_000, description="frames per per-frame task")
    seed: int = Field(default=0, ge=0, le=MAX_ID)


class StageProgress(_Out):
    done: int = Field(description="frames done")
    total: int


class Progress(_Out):
    detect: StageProgress
    trajectory: StageProgress


class Timings(_Out):
    detect_task_seconds: float | None = None
    trajectory_seconds: float | None = None
    wall_seconds: float | None = None


class Summary(_Out):
    """The result's summary (see docs/formats.md): errors over answered true person-frames, misses counted."""

    model_config = ConfigDict(from_attributes=True, extra="allow")

    mean_error_cm: float | None = None
    median_error_cm: float | None = None
    p90_error_cm: float | None = None
    under_10cm: float | None = None
    person_frames_truth: int | None = None
    answered: int | None = None
    missed: int | None = None
    false_answers: int | None = None
    miss_rate: float | None = None
    smoothed_mean_error_cm: float | None = None
    root_mean_error_cm: float | None = None
    frames: int | None = None
    person_frames: int | None = None
    seconds_per_triplet: float | None = None


class JobOut(_Out):
    id: int
    sequence_id: int
    benchmark_id: int | None
    config: str
    library: str | None = Field(description="the registered library's name (null: track-only)")
    library_hash: str | None
    status: JobStatus
    stage: str
    progress: Progress
    timings: Timings
    summary: Summary | None
    error: str | None
    waiting: str | None = Field(description="why a queued job does not start (no worker on its queue)")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class JobPage(_Out):
    items: list[JobOut]
    next_cursor: str | None


class Created(_Out):
    id: int


# -- results --------------------------------------------------------------------------------------------
class ResultPerson(_Out):
    id: int
    joints: dict[str, list[float]] | None = Field(description="8 joints, [x, y, z] metres, world frame")
    angles: dict[str, float] | None = Field(description="13 joint angles, radians")
    root: list[float]
    error_cm: float | None
    root_error_cm: float | None
    smoothed: dict[str, Any] | None
    log_likelihood: float | None
    candidates: int


class ResultFrame(_Out):
    index: int
    people: list[ResultPerson]
    truth: dict[str, int] | None


class ResultDocument(_Out):
    """The result document, schema version ``version`` (docs/formats.md)."""

    version: int
    sequence: dict[str, Any]
    config: dict[str, Any]
    job: dict[str, Any] | None
    summary: Summary
    predictions: dict[str, int] | None
    frames: list[ResultFrame]


class PersonFrames(_Out):
    """One person's (track's) answers, one entry per answered frame in each list."""

    id: int
    frames: list[int] = Field(description="frame indices of this person's answers, increasing")
    error_cm: list[float | None] = Field(description="the on-line answer's Eq. 8 error, cm (0.01); null without one")
    smoothed_error_cm: list[float | None] = Field(
        description="the smoothed answer's error, cm (0.01); null without one (single, papf, or not yet smoothed)"
    )
    root: list[list[float]] = Field(description="the on-line answer's root [x, y, z], metres (1 mm), world frame")
    joints: list[list[float] | None] = Field(
        description="the on-line answer's 8 joints (joint_names) as 24 numbers x0, y0, z0, x1, ..., metres (1 mm); "
        "null without a pose"
    )


class JobFrames(_Out):
    """A job's answers per frame, compact (what the dashboard plots): the answers stored so far, so a
    running job's grow as its trajectory stage goes on."""

    job_id: int
    status: JobStatus
    fps: float
    frames: list[int] = Field(description="the sequence's frame indices")
    joint_names: list[str]
    evaluated: list[int] = Field(description="frames evaluated against ground truth (empty without it)")
    missed: list[int] = Field(description="true people missed in each evaluated frame")
    false_answers: list[int] = Field(description="answers matched to no true person in each evaluated frame")
    people: list[PersonFrames]


# -- benchmarks -----------------------------------------------------------------------------------------
class BenchmarkCreate(_In):
    name: str = Field(default="benchmark", min_length=1, max_length=200)
    sequence_ids: list[Id] = Field(min_length=1, max_length=1000)
    configs: list[Literal[JOB_CONFIGS]] = Field(min_length=1, max_length=10)  # type: ignore[valid-type]
    library: str | None = Field(default=None, min_length=1, max_length=100)
    chunk_size: int | None = Field(default=None, ge=1, le=100_000)
    seed: int = Field(default=0, ge=0, le=MAX_ID)


class BenchmarkRow(_Out):
    sequence_id: int
    config: str
    job_id: int
    status: JobStatus
    summary: Summary | None


class TableRow(_Out):
    """One row of Table 1, as ``posetrellis bench table`` computes it (:func:`services.bench.table.table_rows`)."""

    model_config = ConfigDict(extra="allow")
    config: str
    sequence: str = Field(description='the sequence\'s name, or "all" for the row pooled over them')
    available: bool
    status: str = Field(description="done, failed, missing (not finished yet), incomplete or not available")
    mean_cm: float | None
    std_cm: float | None
    median_cm: float | None
    p90_cm: float | None
    under_10cm: float | None
    seconds_per_triplet: float | None
    reason: str | None = None


class BenchmarkOut(_Out):
    id: int
    name: str
    configs: list[str]
    done: int
    total: int
    rows: list[BenchmarkRow] = Field(description="one per sequence and configuration")
    table: list[TableRow] = Field(
        description="Table 1 over the finished jobs, per configuration one row per sequence and one pooled (all); "
        "the other columns are those of bench table's table.json"
    )
    jobs: list[JobOut]
    created_at: datetime


class BenchmarkBrief(_Out):
    id: int
    name: str
    configs: list[str]
    done: int = Field(description="jobs succeeded")
    failed: int
    total: int
    created_at: datetime


class BenchmarkPage(_Out):
    items: list[BenchmarkBrief]
    next_cursor: str | None
