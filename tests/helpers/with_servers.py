"""Run a command (the test suite) with a PostgreSQL and a Redis to talk to.

    python -m tests.helpers.with_servers -- pytest -q

For each server, the configured address is tried first (``POSETRELLIS_TEST_PG_HOST``, ``_PG_PORT``,
``_PG_USER``, ``_PG_DB`` and ``POSETRELLIS_TEST_REDIS_URL``, read as ``tests/helpers/servers.py`` reads
them; by default the machine's servers on 127.0.0.1:5432 and 6379). If it answers, the command uses it
as it is. If not, a throwaway instance is started for the run: a new data directory under the
temporary directory, a free port on 127.0.0.1, trust authentication, no durability (PostgreSQL
without fsync, Redis without persistence). The command then gets the variables above pointing at
it, plus ``POSETRELLIS_TEST_PG_DATA`` and ``POSETRELLIS_TEST_PG_CTL`` (PostgreSQL) or
``POSETRELLIS_TEST_REDIS_CONF`` (Redis), from which the tests' ``restart_postgres`` and
``restart_redis`` restart that instance and not the machine's. The instances are stopped and their
directory removed when the command ends, fails, or is interrupted (Ctrl-C reaches the command
itself; SIGTERM and SIGHUP are passed on to it). Instances left behind by a run that was killed
outright are removed by the next run.

Server binaries missing (no ``initdb`` under ``/usr/lib/postgresql/<version>/bin``, no ``redis-server``)
are installed from Debian's packages ``postgresql`` and ``redis-server`` when running as root; otherwise
the ``apt-get`` line to run is printed and the command runs without that server (its integration tests
skip, or fail under ``CI``).

The exit status is the command's.
"""

from __future__ import annotations

import contextlib
import functools
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

PREFIX = "posetrellis-test-servers-"
PG_PACKAGE = "postgresql"
REDIS_PACKAGE = "redis-server"
WAIT_SECONDS = 60.0


def log(message: str) -> None:
    print(f"with_servers: {message}", file=sys.stderr, flush=True)


# -- probing ----------------------------------------------------------------------------------
def pg_reachable(host: str, port: int, user: str, dbname: str) -> bool:
    """Whether a PostgreSQL at ``host:port`` lets ``user`` into ``dbname`` without a password."""
    import psycopg

    try:
        with psycopg.connect(host=host, port=port, user=user, dbname=dbname, connect_timeout=3):
            return True
    except psycopg.OperationalError:
        return False


def redis_reachable(url: str) -> bool:
    """Whether the Redis at ``url`` answers PING."""
    import redis

    try:
        return bool(redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2).ping())
    except redis.RedisError:
        return False


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(condition: Callable[[], bool], seconds: float = WAIT_SECONDS) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


# -- binaries and packages --------------------------------------------------------------------
def pg_bin_dir() -> Path | None:
    """The newest ``/usr/lib/postgresql/<version>/bin`` with ``initdb`` (Debian keeps them off PATH)."""
    found = [p.parent for p in Path("/usr/lib/postgresql").glob("*/bin/initdb")]
    found.sort(key=lambda p: [int(x) for x in re.findall(r"\d+", p.parent.name)] or [0])
    if found:
        return found[-1]
    initdb = shutil.which("initdb")
    return Path(initdb).resolve().parent if initdb else None


def ensure_packages(packages: list[str]) -> bool:
    """Install Debian ``packages`` as root; otherwise print the command to run. True if installed now."""
    if not packages:
        return True
    words = " ".join(packages)
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        log(f"missing Debian packages; run: sudo apt-get install -y {words}")
        return False
    log(f"installing Debian packages: {words}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "update", "-qq"], check=True, env=env)
    subprocess.run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *packages], check=True, env=env)
    return True


# -- running as the data directory's owner ----------------------------------------------------
def _owner_uid() -> int:
    """The user a throwaway PostgreSQL runs as: ourselves, or ``postgres`` (or ``nobody``) as root,
    since initdb and pg_ctl refuse to run as root."""
    if os.geteuid() != 0:
        return os.geteuid()
    for name in ("postgres", "nobody"):
        with contextlib.suppress(KeyError):
            return pwd.getpwnam(name).pw_uid
    raise RuntimeError("running as root, and there is neither a postgres nor a nobody user to run PostgreSQL as")


def _as_owner_of(path: Path, cmd: list[str]) -> list[str]:
    uid = path.stat().st_uid
    if os.geteuid() == 0 and uid != 0:
        return ["runuser", "-u", pwd.getpwuid(uid).pw_name, "--", *cmd]
    return cmd


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)


# -- PostgreSQL -------------------------------------------------------------------------------
def pg_ctl(pg_ctl_path: str | Path, data: str | Path, *args: str) -> subprocess.CompletedProcess[str]:
    """Run ``pg_ctl -D data ARGS`` as the data directory's owner (its log goes beside the directory)."""
    data = Path(data)
    cmd = [str(pg_ctl_path), "-D", str(data), "-l", str(data.parent / "postgresql.log"), *args]
    return _run(_as_owner_of(data, cmd), cwd=data.parent)


def start_postgres(base: Path, bin_dir: Path, user: str, dbname: str) -> dict[str, str]:
    """initdb a cluster in ``base/pg/data`` (superuser ``user``, trust), start it on a free port and create
    ``dbname``; returns the environment that points the tests at it."""
    import psycopg

    pg = base / "pg"
    pg.mkdir()
    uid = _owner_uid()
    os.chown(pg, uid, -1)
    data = pg / "data"
    init = [str(bin_dir / "initdb"), "-D", str(data), "-U", user, "--auth=trust", "-E", "UTF8", "--no-locale", "-N"]
    done = _run(_as_owner_of(pg, init), cwd=pg)
    if done.returncode != 0:
        raise RuntimeError(f"initdb failed:\n{done.stdout}{done.stderr}")
    with (data / "postgresql.conf").open("a") as fh:
        fh.write("include 'throwaway.conf'\n")
    for _ in range(3):
        port = free_port()
        # TCP only (no socket file whose path could be too long), and no durability: it is thrown away
        (data / "throwaway.conf").write_text(
            f"port = {port}\nlisten_addresses = '127.0.0.1'\nunix_socket_directories = ''\n"
            "fsync = off\nsynchronous_commit = off\nfull_page_writes = off\n"
        )
        os.chown(data / "throwaway.conf", uid, -1)
        started = pg_ctl(bin_dir / "pg_ctl", data, "-w", "-t", str(int(WAIT_SECONDS)), "start")
        if started.returncode == 0 and _wait(functools.partial(pg_reachable, "127.0.0.1", port, user, "postgres")):
            break
        pg_ctl(bin_dir / "pg_ctl", data, "-m", "immediate", "stop")
    else:
        log_text = (pg / "postgresql.log").read_text(errors="replace")[-3000:]
        raise RuntimeError(f"the throwaway PostgreSQL did not start:\n{log_text}")
    if dbname != "postgres":
        with psycopg.connect(host="127.0.0.1", port=port, user=user, dbname="postgres", autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{dbname}"')
    return {
        "POSETRELLIS_TEST_PG_HOST": "127.0.0.1",
        "POSETRELLIS_TEST_PG_PORT": str(port),
        "POSETRELLIS_TEST_PG_USER": user,
        "POSETRELLIS_TEST_PG_DB": dbname,
        "POSETRELLIS_TEST_PG_DATA": str(data),
        "POSETRELLIS_TEST_PG_CTL": str(bin_dir / "pg_ctl"),
    }


def restart_postgres(pg_ctl_path: str | Path, data: str | Path) -> None:
    """Restart a throwaway cluster (fast shutdown: open connections are cut)."""
    done = pg_ctl(pg_ctl_path, data, "-w", "-t", str(int(WAIT_SECONDS)), "-m", "fast", "restart")
    if done.returncode != 0:
        raise RuntimeError(f"pg_ctl restart failed:\n{done.stdout}{done.stderr}")


def stop_postgres(pg_ctl_path: str | Path, data: str | Path) -> None:
    """Stop a throwaway cluster: fast shutdown, else immediate."""
    if pg_ctl(pg_ctl_path, data, "-w", "-t", "30", "-m", "fast", "stop").returncode != 0:
        pg_ctl(pg_ctl_path, data, "-w", "-t", "30", "-m", "immediate", "stop")


# -- Redis ------------------------------------------------------------------------------------
def _redis_port(conf: Path) -> int:
    match = re.search(r"^port (\d+)$", conf.read_text(), re.MULTILINE)
    if match is None:
        raise RuntimeError(f"{conf} names no port")
    return int(match.group(1))


def start_redis(base: Path) -> dict[str, str]:
    """Start a Redis on a free port that keeps nothing on disk; returns the environment for the tests."""
    rdir = base / "redis"
    rdir.mkdir()
    conf = rdir / "redis.conf"
    for _ in range(3):
        port = free_port()
        conf.write_text(
            f'port {port}\nbind 127.0.0.1\nsave ""\nappendonly no\ndaemonize yes\n'
            f"dir {rdir}\npidfile {rdir / 'redis.pid'}\nlogfile {rdir / 'redis.log'}\n"
        )
        url = f"redis://127.0.0.1:{port}"
        if _run(["redis-server", str(conf)], cwd=rdir).returncode == 0 and _wait(
            functools.partial(_is_ours, url, conf), 10
        ):
            return {"POSETRELLIS_TEST_REDIS_URL": url, "POSETRELLIS_TEST_REDIS_CONF": str(conf)}
        stop_redis(conf)
    log_text = (rdir / "redis.log").read_text(errors="replace")[-3000:] if (rdir / "redis.log").exists() else ""
    raise RuntimeError(f"the throwaway Redis did not start:\n{log_text}")


def _is_ours(url: str, conf: Path) -> bool:
    """Whether the Redis answering at ``url`` is the one started with ``conf`` (it daemonizes before it
    binds, so a port taken meanwhile would show someone else's)."""
    import redis

    try:
        pid = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=2).info("server")["process_id"]
    except redis.RedisError:
        return False
    return bool(pid == _redis_pid(conf))


def _redis_pid(conf: Path) -> int | None:
    """The pid in the instance's pidfile, if that process is still a redis-server."""
    try:
        pid = int((conf.parent / "redis.pid").read_text().strip())
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (OSError, ValueError):
        return None
    return pid if b"redis-server" in cmdline else None


def stop_redis(conf: str | Path) -> None:
    """Stop a throwaway Redis (SHUTDOWN NOSAVE, else SIGKILL) and wait until its process is gone."""
    conf = Path(conf)
    pid = _redis_pid(conf)
    if pid is None:
        return
    _run(["redis-cli", "-h", "127.0.0.1", "-p", str(_redis_port(conf)), "shutdown", "nosave"], cwd=conf.parent)
    if not _wait(lambda: _redis_pid(conf) != pid, 10):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        _wait(lambda: _redis_pid(conf) != pid, 10)


def restart_redis(conf: str | Path) -> None:
    """Restart a throwaway Redis, losing everything in it."""
    conf = Path(conf)
    stop_redis(conf)
    url = f"redis://127.0.0.1:{_redis_port(conf)}"
    if _run(["redis-server", str(conf)], cwd=conf.parent).returncode != 0 or not _wait(
        functools.partial(_is_ours, url, conf), 10
    ):
        raise RuntimeError("the throwaway redis did not come back")


# -- the run ----------------------------------------------------------------------------------
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stop_all(base: Path) -> None:
    data = base / "pg" / "data"
    if (data / "postmaster.pid").exists():
        bin_dir = pg_bin_dir()
        if bin_dir is not None:
            stop_postgres(bin_dir / "pg_ctl", data)
    conf = base / "redis" / "redis.conf"
    if conf.exists():
        stop_redis(conf)
    shutil.rmtree(base, ignore_errors=True)


def remove_stale(tmp: Path) -> None:
    """Stop and remove the instances of earlier runs whose orchestrating process is gone (killed outright)."""
    for base in tmp.glob(PREFIX + "*"):
        try:
            owner = int((base / "owner.pid").read_text().strip())
        except (OSError, ValueError):
            continue
        if base.stat().st_uid == os.geteuid() and not _alive(owner):
            log(f"removing the throwaway servers left by process {owner} in {base}")
            _stop_all(base)


@contextlib.contextmanager
def running_servers(environ: dict[str, str]) -> Iterator[dict[str, str]]:
    """The environment for a test run: ``environ``, pointed at throwaway servers where the configured ones
    do not answer; the throwaway servers are stopped and removed on leaving."""
    env = dict(environ)
    tmp = Path(tempfile.gettempdir())
    remove_stale(tmp)
    pg_host = env.get("POSETRELLIS_TEST_PG_HOST", "127.0.0.1")
    pg_port = int(env.get("POSETRELLIS_TEST_PG_PORT", "5432"))
    pg_user = env.get("POSETRELLIS_TEST_PG_USER", "postgres")
    pg_db = env.get("POSETRELLIS_TEST_PG_DB", "test")
    redis_url = env.get("POSETRELLIS_TEST_REDIS_URL", "redis://127.0.0.1:6379")
    need_pg = not pg_reachable(pg_host, pg_port, pg_user, pg_db)
    need_redis = not redis_reachable(redis_url)
    if not need_pg:
        log(f"PostgreSQL: the one at {pg_host}:{pg_port}")
    if not need_redis:
        log(f"Redis: the one at {redis_url}")
    if not (need_pg or need_redis):
        yield env
        return
    missing = []
    if need_pg and pg_bin_dir() is None:
        missing.append(PG_PACKAGE)
    if need_redis and shutil.which("redis-server") is None:
        missing.append(REDIS_PACKAGE)
    if not ensure_packages(missing):
        need_pg = need_pg and PG_PACKAGE not in missing
        need_redis = need_redis and REDIS_PACKAGE not in missing
    base = Path(tempfile.mkdtemp(prefix=PREFIX, dir=tmp))
    (base / "owner.pid").write_text(f"{os.getpid()}\n")
    os.chmod(base, 0o755)  # a throwaway PostgreSQL runs as another user when we are root
    try:
        if need_pg:
            bin_dir = pg_bin_dir()
            if bin_dir is None:
                raise RuntimeError("PostgreSQL was installed, but no initdb is found")
            env.update(start_postgres(base, bin_dir, pg_user, pg_db))
            log(f"PostgreSQL: a throwaway one at 127.0.0.1:{env['POSETRELLIS_TEST_PG_PORT']} (in {base})")
        if need_redis:
            env.update(start_redis(base))
            log(f"Redis: a throwaway one at {env['POSETRELLIS_TEST_REDIS_URL']} (in {base})")
        yield env
    finally:
        _stop_all(base)
        log(f"stopped the throwaway servers and removed {base}")


def main(argv: list[str]) -> int:
    cmd = argv[1:] if argv[:1] == ["--"] else argv
    if not cmd:
        print("usage: python -m tests.helpers.with_servers -- COMMAND [ARGS...]", file=sys.stderr)
        return 2
    child: subprocess.Popen[bytes] | None = None

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if child is None:  # still starting servers: stop, cleaning up what was started
            raise SystemExit(128 + signum)
        # Ctrl-C reaches the command (same process group) by itself; other signals are passed on.
        # Either way: wait for the command to finish, then clean up.
        if signum != signal.SIGINT and child.poll() is None:
            child.send_signal(signum)

    # a handler, not SIG_IGN, which the command would inherit
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    try:
        with running_servers(dict(os.environ)) as env:
            child = subprocess.Popen(cmd, env=env)
            code = child.wait()
    except (RuntimeError, OSError, subprocess.CalledProcessError) as exc:
        log(f"error: {exc}")
        return 1
    return 128 - code if code < 0 else code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
