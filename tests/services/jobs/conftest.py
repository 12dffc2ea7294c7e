"""Real deployments for job tests: worker processes started as the CLI starts them, real servers."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.io.sequence import open_sequence
from services.jobs import status as job_status
from services.jobs import submit
from services.jobs.queue import client
from services.persistence import repositories as repo
from services.persistence.db import dispose_engines, transaction
from services.persistence.schema import upgrade_database
from services.persistence.storage import store_sequence
from services.pipeline.config import PipelineConfig, job_config
from services.pipeline.result import result_content as comparable  # noqa: F401 (the job tests compare results with it)
from services.pipeline.run import run_direct
from services.settings import Settings
from tests.helpers.scenes import write_scene
from tests.helpers.servers import REDIS_URL, fresh_pg_database, require_redis

REPO = Path(__file__).resolve().parents[3]
FRAMES = 12


def cheap_config(chunk_size: int = 2) -> PipelineConfig:
    """A cheap configuration: short warm-up, so that many small chunks stay fast."""
    return job_config("single", {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}}, chunk_size=chunk_size)


class Deployment:
    """Worker processes for one settings object; each is a real ``celery worker`` process."""

    def __init__(self, settings: Settings, log_dir: Path) -> None:
        self.settings = settings
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen[bytes]] = []
        self.app = client(settings)

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update(
            POSETRELLIS_HOME=str(self.settings.home),
            POSETRELLIS_DATABASE_URL=self.settings.database_url,
            POSETRELLIS_BROKER_URL=self.settings.broker_url,
            POSETRELLIS_STALL_SECONDS=str(self.settings.stall_seconds),
            POSETRELLIS_HEARTBEAT_SECONDS=str(self.settings.heartbeat_seconds),
            POSETRELLIS_WORKER_DEAD_SECONDS=str(self.settings.worker_dead_seconds),
            POSETRELLIS_TASK_RETRIES=str(self.settings.task_retries),
            PYTHONWARNINGS="ignore",
        )
        return env

    def start_worker(
        self,
        concurrency: int = 1,
        queues: str = "frames,trajectory",
        beat: bool = False,
        env: dict[str, str] | None = None,
    ) -> subprocess.Popen[bytes]:
        k = len(self.procs)
        log = self.log_dir / f"worker{k}.log"
        cmd = [
            sys.executable,
            "-m",
            "celery",
            "-A",
            "workers.app",
            "worker",
            "--queues",
            queues,
            "--concurrency",
            str(concurrency),
            "--loglevel",
            "INFO",
            "--without-gossip",
            "--without-mingle",
            "-n",
            f"w{k}@%h",
        ]
        if beat:
            cmd += ["--beat", "--schedule", str(self.log_dir / f"beat{k}")]
        with log.open("wb") as fh:
            proc = subprocess.Popen(
                cmd,
                env={**self.env(), **(env or {})},
                stdout=fh,
                stderr=subprocess.STDOUT,
                cwd=REPO,
                start_new_session=True,
            )
        self.procs.append(proc)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if b" ready." in log.read_bytes():
                return proc
            if proc.poll() is not None:
                raise RuntimeError(f"worker exited early:\n{log.read_text()}")
            time.sleep(0.2)
        raise RuntimeError(f"worker not ready in 60 s:\n{log.read_text()}")

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()

    def logs(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-4000:] for p in sorted(self.log_dir.glob("worker*.log")))

    def submit(self, sequence: Path, config: PipelineConfig) -> int:
        upgrade_database(self.settings.database_url)
        stored = store_sequence(sequence, self.settings.sequences_dir)
        with transaction(self.settings.database_url) as s:
            job_id = submit.create_job(s, submit.record_sequence(s, stored).id, config).id
            submit.enqueue(s, self.app, job_id)
        return int(job_id)

    def result(self, job_id: int) -> dict[str, Any]:
        with transaction(self.settings.database_url) as s:
            return job_status.job_result(s, job_id)

    def wait(self, job_id: int, timeout: float = 240) -> dict[str, Any]:
        try:
            return job_status.wait(self.settings, self.app, job_id, poll=0.3, timeout=timeout)
        except TimeoutError as exc:
            raise AssertionError(f"{exc}\n{self.logs()}") from None

    def poll(self, job_id: int, timeout: float = 240) -> dict[str, Any]:
        """Wait for a job by reading its status only (no reconciling here: the deployment must do it)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with transaction(self.settings.database_url) as s:
                    st = job_status.job_status(s, job_id)
            except Exception:  # the database may be restarting
                dispose_engines()
                time.sleep(0.3)
                continue
            if st["status"] in ("done", "failed"):
                return st
            time.sleep(0.3)
        raise AssertionError(f"job {job_id} not finished after {timeout} s\n{self.logs()}")

    def pool_workers(self) -> set[str]:
        """``host:pid`` of the pool processes of the running workers: the names chunks are recorded under."""
        host = socket.gethostname()
        names = set()
        for p in self.procs:
            if p.poll() is None:
                children = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
                names |= {f"{host}:{pid}" for pid in children}
        return names

    def pool_pids(self, worker: subprocess.Popen[bytes]) -> list[int]:
        """Pids of one worker's pool processes."""
        return [int(x) for x in Path(f"/proc/{worker.pid}/task/{worker.pid}/children").read_text().split()]

    def job(self, job_id: int) -> Any:
        """The job's row, as committed now (detached: attributes read inside the transaction)."""
        with transaction(self.settings.database_url) as s:
            job = repo.get_job(s, job_id)
            assert job is not None
            _ = (job.status, job.frames_tracked)
            s.expunge(job)
            return job

    def checkpoint(self, job_id: int) -> tuple[int, bool]:
        """The frames behind the job's trajectory checkpoint (0 without one), and whether it is a blob."""
        from services.persistence.models import JobCheckpoint

        with transaction(self.settings.database_url) as s:
            row = s.get(JobCheckpoint, job_id)
            return (0, False) if row is None else (int(row.frames), row.blob is not None)

    def chunks(self, job_id: int) -> list[Any]:
        with transaction(self.settings.database_url) as s:
            return repo.chunks_of(s, job_id)


@pytest.fixture(scope="session")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("scene") / "seq", n_frames=FRAMES, people=2, seed=3)


@pytest.fixture(scope="session")
def direct(scene: Path) -> dict[str, Any]:
    """The reference: both stages called directly, without queue or database."""
    with open_sequence(scene) as seq:
        return run_direct(seq, cheap_config())


@contextlib.contextmanager
def redis_pg_deployment(tmp_path: Path, redis_db: int | None = None, **settings: Any) -> Iterator[Deployment]:
    """Redis (database ``redis_db``, flushed; default ``POSETRELLIS_TEST_REDIS_DB`` or 9: test runs sharing
    one Redis at once need different ones, or their workers take each other's tasks) and a fresh
    PostgreSQL database with the schema, with a Deployment on them."""
    require_redis()
    import redis

    if redis_db is None:
        redis_db = int(os.environ.get("POSETRELLIS_TEST_REDIS_DB", "9"))
    url = REDIS_URL.rstrip("/") + f"/{redis_db}"
    redis.Redis.from_url(url).flushdb()
    with fresh_pg_database() as db:
        settings = {"stall_seconds": 4.0, "task_retries": 30, **settings}
        s = Settings(home=tmp_path / "home", database_url=db, broker_url=url, **settings)
        s.ensure_home()
        upgrade_database(db)  # workers started before the first job beat from the start
        (tmp_path / "logs").mkdir()
        dep = Deployment(s, tmp_path / "logs")
        try:
            yield dep
        finally:
            dep.stop()
            dispose_engines()
            redis.Redis.from_url(url).flushdb()


@pytest.fixture
def redis_pg(tmp_path: Path) -> Iterator[Deployment]:
    with redis_pg_deployment(tmp_path) as dep:
        yield dep
