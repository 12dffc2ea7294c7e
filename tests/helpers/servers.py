"""The real PostgreSQL and Redis for integration tests (fresh database per use).

By default the machine's servers; ``tests/helpers/with_servers.py`` (what ``make test`` runs) points
the variables below at throwaway instances when those do not answer, and the restarts below then
restart those instances.
"""

from __future__ import annotations

import os
import subprocess
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import psycopg
import pytest

from tests.helpers import with_servers

PG_HOST = os.environ.get("POSETRELLIS_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("POSETRELLIS_TEST_PG_PORT", "5432"))
PG_USER = os.environ.get("POSETRELLIS_TEST_PG_USER", "postgres")
PG_ADMIN_DB = os.environ.get("POSETRELLIS_TEST_PG_DB", "test")
REDIS_URL = os.environ.get("POSETRELLIS_TEST_REDIS_URL", "redis://127.0.0.1:6379")
# set by with_servers for its throwaway instances
PG_DATA = os.environ.get("POSETRELLIS_TEST_PG_DATA")
PG_CTL = os.environ.get("POSETRELLIS_TEST_PG_CTL", "pg_ctl")
REDIS_CONF = os.environ.get("POSETRELLIS_TEST_REDIS_CONF")


def pg_available() -> bool:
    try:
        with psycopg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, dbname=PG_ADMIN_DB, connect_timeout=3):
            return True
    except psycopg.OperationalError:
        return False


def require_pg() -> None:
    if not pg_available():
        if os.environ.get("CI"):
            pytest.fail(f"PostgreSQL is not reachable at {PG_HOST}:{PG_PORT} (CI must start it)")
        pytest.skip(f"PostgreSQL is not reachable at {PG_HOST}:{PG_PORT}")


@contextmanager
def fresh_pg_database() -> Iterator[str]:
    """A new, empty PostgreSQL database; yields its SQLAlchemy URL and drops it afterwards."""
    require_pg()
    name = f"pt_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, dbname=PG_ADMIN_DB, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://{PG_USER}@{PG_HOST}:{PG_PORT}/{name}"
    finally:
        from services.persistence.db import dispose_engines

        dispose_engines()
        for _ in range(20):
            try:
                with psycopg.connect(
                    host=PG_HOST, port=PG_PORT, user=PG_USER, dbname=PG_ADMIN_DB, autocommit=True
                ) as conn:
                    conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
                break
            except psycopg.OperationalError:
                time.sleep(0.5)


def redis_available() -> bool:
    import redis

    try:
        return bool(redis.Redis.from_url(REDIS_URL, socket_connect_timeout=2).ping())
    except redis.RedisError:
        return False


def require_redis() -> None:
    if not redis_available():
        if os.environ.get("CI"):
            pytest.fail(f"Redis is not reachable at {REDIS_URL} (CI must start it)")
        pytest.skip(f"Redis is not reachable at {REDIS_URL}")


def restart_redis() -> None:
    """Stop the tests' Redis (losing everything in it, as it keeps nothing on disk) and start it again."""
    if REDIS_CONF:
        with_servers.restart_redis(REDIS_CONF)
        return
    subprocess.run(
        ["redis-cli", "-h", "127.0.0.1", "-p", "6379", "shutdown", "nosave"], check=False, capture_output=True
    )
    for _ in range(50):
        if not redis_available():
            break
        time.sleep(0.1)
    subprocess.run(
        [
            "redis-server",
            "--daemonize",
            "yes",
            "--bind",
            "127.0.0.1",
            "-::1",
            "--port",
            "6379",
            "--save",
            "",
            "--appendonly",
            "no",
            "--dir",
            "/var/lib/redis",
            "--logfile",
            "/var/log/redis/ci.log",
        ],
        check=True,
    )
    for _ in range(100):
        if redis_available():
            return
        time.sleep(0.1)
    raise RuntimeError("redis did not come back")


def restart_postgres() -> None:
    """Restart the tests' PostgreSQL (fast shutdown: open connections are cut)."""
    if PG_DATA:
        with_servers.restart_postgres(PG_CTL, PG_DATA)
        if not pg_available():
            raise RuntimeError("postgresql did not come back")
        return
    version = sorted(os.listdir("/etc/postgresql"))[-1]
    subprocess.run(
        ["pg_ctlcluster", "--skip-systemctl-redirect", version, "main", "restart", "-m", "fast"],
        check=True,
        capture_output=True,
    )
    for _ in range(100):
        if pg_available():
            return
        time.sleep(0.1)
    raise RuntimeError("postgresql did not come back")
