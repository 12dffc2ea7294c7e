"""`make test`'s throwaway servers (tests/helpers/with_servers.py), started for real with nothing at the
configured addresses: the command talks to them, restarts them, and nothing of them is left afterwards,
whether the command passes, fails or is interrupted; the machine's own servers are not touched."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import with_servers
from tests.helpers.servers import PG_ADMIN_DB, PG_HOST, PG_PORT, PG_USER, REDIS_URL

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration, pytest.mark.slow]

# the command run under with_servers: report what it was given, check both servers answer, restart them
# when asked (reporting which processes served before and after), then exit with the code asked for (or
# wait to be interrupted)
CHILD = """
import json, os, sys, time
import psycopg, redis
from tests.helpers import servers

def serving():
    with psycopg.connect(host=servers.PG_HOST, port=servers.PG_PORT, user=servers.PG_USER,
                         dbname=servers.PG_ADMIN_DB) as conn:
        pg = str(conn.execute("SELECT pg_postmaster_start_time()").fetchone()[0])
    return [pg, redis.Redis.from_url(servers.REDIS_URL).info("server")["process_id"]]

env = {k: v for k, v in os.environ.items() if k.startswith("POSETRELLIS_TEST_")}
doc = {"env": env, "ok": [servers.pg_available(), servers.redis_available()], "serving": [serving()]}
if "restart" in sys.argv:
    servers.restart_redis()
    servers.restart_postgres()
    doc["ok"] += [servers.pg_available(), servers.redis_available()]
    doc["serving"].append(serving())
print(json.dumps(doc), flush=True)
if "wait" in sys.argv:
    time.sleep(120)
sys.exit(int(sys.argv[1]))
"""


@pytest.fixture(autouse=True)
def servers_binaries() -> None:
    missing = [
        what
        for what, found in (
            ("initdb", with_servers.pg_bin_dir()),
            ("redis-server", with_servers.shutil.which("redis-server")),
        )
        if found is None
    ]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"not installed: {', '.join(missing)}")
        pytest.skip(f"not installed: {', '.join(missing)}")


def nothing_there() -> dict[str, str]:
    """The environment with the configured addresses on ports where nothing listens."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("POSETRELLIS_TEST_")}
    env["POSETRELLIS_TEST_PG_PORT"] = str(with_servers.free_port())
    env["POSETRELLIS_TEST_REDIS_URL"] = f"redis://127.0.0.1:{with_servers.free_port()}"
    return env


def start(env: dict[str, str], *args: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "tests.helpers.with_servers", "--", sys.executable, "-c", CHILD, *args]
    return subprocess.Popen(
        cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )


def report(proc: subprocess.Popen[str]) -> dict[str, Any]:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line, proc.communicate()[1]
    return dict(json.loads(line))


def base_dir(stderr: str) -> Path:
    match = re.search(r"a throwaway one at \S+ \(in (\S+)\)", stderr)
    assert match, stderr
    return Path(match.group(1))


def processes_of(given: dict[str, str]) -> list[str]:
    """The running processes (not zombies) of the throwaway servers in ``given``: PostgreSQL's name its data
    directory, Redis names its address in its process title."""
    data = given["POSETRELLIS_TEST_PG_DATA"]
    redis_title = "redis-server " + given["POSETRELLIS_TEST_REDIS_URL"].removeprefix("redis://")
    found = []
    for proc in Path("/proc").iterdir():
        try:
            args = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile, or not a process
            continue
        if data in args or args == redis_title:
            found.append(args)
    return found


def machine_servers() -> tuple[Any, Any]:
    """Start time of the configured PostgreSQL and pid of the configured Redis (None where not running)."""
    import psycopg
    import redis

    try:
        with psycopg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, dbname=PG_ADMIN_DB, connect_timeout=3) as c:
            pg = c.execute("SELECT pg_postmaster_start_time()").fetchone()
    except psycopg.OperationalError:
        pg = None
    try:
        rd = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=2).info("server")["process_id"]
    except redis.RedisError:
        rd = None
    return pg, rd


def assert_gone(given: dict[str, str], stderr: str) -> None:
    assert f"stopped the throwaway servers and removed {base_dir(stderr)}" in stderr, stderr
    assert not base_dir(stderr).exists()
    assert processes_of(given) == []


def test_throwaway_servers_serve_restart_and_go_away():
    before = machine_servers()
    env = nothing_there()
    proc = start(env, "3", "restart")
    got = report(proc)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 3  # the command's own exit status
    assert got["ok"] == [True, True, True, True]
    (pg_before, redis_before), (pg_after, redis_after) = got["serving"]
    assert pg_after != pg_before and redis_after != redis_before  # both were restarted
    given = got["env"]
    assert given["POSETRELLIS_TEST_PG_PORT"] != env["POSETRELLIS_TEST_PG_PORT"]
    assert given["POSETRELLIS_TEST_REDIS_URL"] != env["POSETRELLIS_TEST_REDIS_URL"]
    assert (given["POSETRELLIS_TEST_PG_USER"], given["POSETRELLIS_TEST_PG_DB"]) == ("postgres", "test")
    base = base_dir(stderr)
    assert given["POSETRELLIS_TEST_PG_DATA"] == str(base / "pg" / "data")
    assert given["POSETRELLIS_TEST_REDIS_CONF"] == str(base / "redis" / "redis.conf")
    assert_gone(given, stderr)
    assert machine_servers() == before


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_an_interrupted_run_removes_its_servers(how):
    before = machine_servers()
    proc = start(nothing_there(), "0", "wait")
    got = report(proc)
    assert got["ok"] == [True, True] and len(processes_of(got["env"])) >= 2
    if how == "ctrl-c":  # the terminal sends SIGINT to the whole foreground process group
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode != 0
    assert_gone(got["env"], stderr)
    assert machine_servers() == before


def test_servers_left_by_a_killed_run_are_removed_by_the_next():
    proc = start(nothing_there(), "0", "wait")
    given = report(proc)["env"]
    base = Path(given["POSETRELLIS_TEST_PG_DATA"]).parents[1]
    os.killpg(proc.pid, signal.SIGKILL)  # the orchestrator and its command die; the servers live on
    proc.communicate()
    assert base.exists() and len(processes_of(given)) >= 2
    again = start(nothing_there(), "0")
    report(again)
    _, stderr = again.communicate(timeout=120)
    assert f"removing the throwaway servers left by process {proc.pid} in {base}" in stderr
    assert not base.exists() and processes_of(given) == []
