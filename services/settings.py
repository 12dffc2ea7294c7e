"""The one Settings object, environment-driven, shared by the CLI, the API, the workers and Alembic.

Every variable has the prefix ``POSETRELLIS_``:

``POSETRELLIS_HOME``
    Folder of the embedded default (default ``~/.posetrellis``): the SQLite database, the
    SQLite broker, stored sequences and results.
``POSETRELLIS_DATABASE_URL``
    SQLAlchemy URL; default ``sqlite:///$POSETRELLIS_HOME/posetrellis.db``. For PostgreSQL use
    ``postgresql+psycopg://user@host:5432/dbname``.
``POSETRELLIS_BROKER_URL``
    Celery broker; default kombu's SQLAlchemy transport on SQLite,
    ``sqla+sqlite:///$POSETRELLIS_HOME/broker.db`` (no server needed). For Redis use
    ``redis://127.0.0.1:6379/0``.
``POSETRELLIS_DATA``
    The real data folder for benchmarks (default ``../shared/data`` beside the checkout, if present).
``POSETRELLIS_LIBRARY``
    The server's default exemplar library for jobs that name none: the name of a registered library
    (``posetrellis library register``) or the path of a library file (registered under its file
    name on first use). Unset: every job must name one, or ask for ``config: track-only``.
``POSETRELLIS_WARM_CACHE``
    1 (default): workers keep the voxel lookups and empty-scene estimates they make in
    ``$POSETRELLIS_HOME/cache`` and load them on their next start; 0: every pool makes its own.
``POSETRELLIS_MAX_UPLOAD_BYTES``, ``POSETRELLIS_ARCHIVE_MAX_MEMBERS``, ``..._MAX_BYTES``, ``..._MAX_RATIO``
    What one sequence upload may be: its request body (default 8 GiB; a larger declared
    ``Content-Length`` is answered 413 before anything is read), and what its archive may unpack
    to (200 000 members, 32 GiB, 10 times the archive's size), enforced while extracting.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

if TYPE_CHECKING:
    from services.io.sequence import ArchiveLimits


class Settings(BaseSettings):
    """Deployment settings (not compute parameters: those live in typed configs stored with each job)."""

    model_config = SettingsConfigDict(env_prefix="POSETRELLIS_", extra="ignore")

    home: Path = Field(default_factory=lambda: Path.home() / ".posetrellis")
    database_url: str = ""
    broker_url: str = ""
    data: Path | None = None
    stall_seconds: float = 120.0
    """A queued task that no worker has started for this long is sent again (lost messages: a broker
    restarted without persistence)."""
    heartbeat_seconds: float = Field(default=3.0, gt=0)
    """Each worker records that it is alive (the ``workers`` table) every this many seconds, and looks
    for work lost by dead workers as often."""
    worker_dead_seconds: float = Field(default=15.0, gt=0)
    """A worker silent for this long is dead: the chunks and trajectory stages it held are sent again at
    once. Work held by a live worker is never sent again, however long it runs."""
    broker_poll_seconds: float = Field(default=0.1, gt=0)
    """How often a worker polls a broker that cannot push messages (the embedded SQLite broker): kombu's
    default of 1 s left a free pool process idle for up to a second before each task."""
    task_retries: int = 5
    """How often a task is retried after a transient error (connection lost, database restarting)."""
    trajectory_checkpoint_frames: int = Field(default=25, ge=1)
    """The temporal configurations' trajectory stage stores its whole state (tens of MB per person at
    N = 500) every this many frames; answers are committed every 5 frames regardless."""

    warm_cache: bool = True
    """Workers keep the voxel lookups and empty-scene estimates they make in ``$POSETRELLIS_HOME/cache`` and
    load them from there on their next start (:mod:`services.io.warm_cache`); 0 turns that off."""

    library: str | None = None
    """The default exemplar library: a registered name or a library file (see the module docstring)."""
    max_upload_bytes: int = Field(default=8 * 1024**3, ge=1)
    archive_max_members: int = Field(default=200_000, ge=1)
    archive_max_bytes: int = Field(default=32 * 1024**3, ge=1)
    archive_max_ratio: float = Field(default=10.0, gt=0)

    def model_post_init(self, __context: object) -> None:
        home = Path(os.path.expanduser(str(self.home)))
        object.__setattr__(self, "home", home)
        if not self.database_url:
            object.__setattr__(self, "database_url", f"sqlite:///{home / 'posetrellis.db'}")
        if not self.broker_url:
            object.__setattr__(self, "broker_url", f"sqla+sqlite:///{home / 'broker.db'}")

    @property
    def embedded_broker(self) -> bool:
        """Whether the broker needs no server (SQLite or the filesystem transport)."""
        return self.broker_url.startswith(("sqla+sqlite", "filesystem"))

    @property
    def archive_limits(self) -> ArchiveLimits:
        """The limits every uploaded archive is extracted within."""
        from services.io.sequence import ArchiveLimits

        return ArchiveLimits(
            max_members=self.archive_max_members, max_bytes=self.archive_max_bytes, max_ratio=self.archive_max_ratio
        )

    @property
    def sequences_dir(self) -> Path:
        return self.home / "sequences"

    @property
    def results_dir(self) -> Path:
        return self.home / "results"

    @property
    def cache_dir(self) -> Path:
        """What workers make on start-up and share (:attr:`warm_cache`)."""
        return self.home / "cache"

    def ensure_home(self) -> None:
        """Create the home folders the embedded default writes to."""
        for p in (self.home, self.sequences_dir, self.results_dir):
            p.mkdir(parents=True, exist_ok=True)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read once from the environment."""
    return Settings()
