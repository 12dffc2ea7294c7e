"""``posetrellis run``, ``worker`` and ``users``: the job pipeline from the command line."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from services.cli.errors import CliError


def register(sub: Any) -> None:
    r = sub.add_parser(
        "run",
        help="estimate 3D poses in a sequence through the job pipeline and write the result JSON",
        description=(
            "Store the sequence, create a job, run it on Celery workers (a local pool using all cores is started "
            "and stopped unless --workers 0), show progress, and write the result JSON. Uses the embedded default "
            "(SQLite database and broker under POSETRELLIS_HOME) unless POSETRELLIS_DATABASE_URL / "
            "POSETRELLIS_BROKER_URL point elsewhere. The voxel lookup and the empty-scene estimate of the "
            "sequence are made while the pool starts and kept in POSETRELLIS_HOME/cache, where the next run on "
            "the same rig or sequence finds them (POSETRELLIS_WARM_CACHE=0: not kept)."
        ),
    )
    r.add_argument("sequence", metavar="SEQUENCE", help="sequence directory or .zip / .tar.gz of one")
    r.add_argument(
        "--config",
        required=True,
        choices=["single", "s-det", "s-det-pred", "st-det-pred", "papf"],
        help="single: the best verified detection per frame; s-det: the List Viterbi's best trajectory over the "
        "detections; s-det-pred: with predictions fed back (both need --library); papf: the partitioned annealed "
        "particle filter baseline (no library; needs the sequence's groundtruth_angles.json for its first frame); "
        "st-det-pred (texture) is refused until its stage exists",
    )
    r.add_argument(
        "--motion",
        metavar="FILE",
        help="fitted motion model (posetrellis fit motion) for s-det and s-det-pred; default the packaged fit",
    )
    r.add_argument("--out", required=True, metavar="RESULT.json", help="where to write the result document")
    r.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="local worker processes (0: use running workers)"
    )
    r.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        help="frames per per-frame task (part of the configuration and stored with the result: the background "
        "model warms up per chunk); default about two chunks per local worker process, at most 25 (25 with "
        "--workers 0)",
    )
    r.add_argument(
        "--library",
        metavar="DIR",
        help="exemplar library (posetrellis library build) for hypothesis generation; without it only people "
        "and their roots are found",
    )
    r.add_argument(
        "--likelihoods",
        metavar="FILE",
        help="fitted verification likelihoods (posetrellis fit likelihoods); default the packaged fit",
    )
    r.add_argument("--seed", type=int, default=0)
    r.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one parameter of the job's configuration, as the API's overrides do (for example "
        "preprocess.bgs_scale=0.25 or temporal.predictions=100; VALUE is JSON, else a string); repeatable; "
        "stored with the result",
    )
    r.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    r.add_argument(
        "--timeline",
        metavar="FILE",
        help="also write the job's timeline as JSON: each task's process, start, end and CPU seconds, and the "
        "command's phases, in seconds from the command's start; and print how busy each process was",
    )
    r.add_argument(
        "--debug-dir",
        metavar="DIR",
        help="st-det-pred: write per person the adapted textured model from several viewpoints at a few frames "
        "and the texture maps over time (PNG)",
    )
    r.set_defaults(handler=_run)

    w = sub.add_parser(
        "worker",
        help="start a Celery worker for the job pipeline",
        description="Run a Celery worker (workers.app) on the given queues: 'frames' (per-frame tasks), "
        "'trajectory' (the trajectory worker) and 'library' (exemplar library builds: posetrellis library build "
        "--distributed; not consumed unless named). --beat also runs the periodic recovery of lost messages.",
    )
    w.add_argument(
        "--queues",
        default="frames,trajectory",
        help="comma-separated queues of frames, trajectory, library (default frames,trajectory)",
    )
    w.add_argument("--concurrency", type=int, default=None, help="worker processes (default: all cores)")
    w.add_argument(
        "--beat", action="store_true", help="also run the periodic reconcile task (one worker per deployment)"
    )
    w.add_argument("--loglevel", default="INFO")
    w.add_argument(
        "--library", metavar="DIR", help="exemplar library to load before the pool forks (shared by its processes)"
    )
    w.set_defaults(handler=_worker)

    v = sub.add_parser(
        "serve",
        help="run the HTTP API (uvicorn)",
        description="Serve the HTTP API (api.app) with uvicorn. Jobs it creates run on the workers "
        "('posetrellis worker'); the database schema is brought up to date first.",
    )
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8000)
    v.set_defaults(handler=_serve)

    u = sub.add_parser("users", help="manage API users")
    usub = u.add_subparsers(dest="users_command", metavar="ACTION", parser_class=type(u))
    usub.required = True
    c = usub.add_parser("create", help="create a user and print its API token (shown once)")
    c.add_argument("name", metavar="NAME")
    c.set_defaults(handler=_users_create)
    ls = usub.add_parser("list", help="list users with their number of live tokens")
    ls.set_defaults(handler=_users_list)
    rv = usub.add_parser("revoke", help="revoke every API token of a user (their data stays)")
    rv.add_argument("name", metavar="NAME")
    rv.set_defaults(handler=_users_revoke)


def worker_command(
    queues: str, concurrency: int | None, beat: bool = False, loglevel: str = "INFO", prefix: str = "posetrellis"
) -> list[str]:
    """The ``celery worker`` command line; every worker gets a node name of its own (its liveness is kept
    under that name, :func:`services.jobs.queue.unique_node_name`)."""
    from services.jobs.queue import QUEUES, unique_node_name

    names = [q.strip() for q in queues.split(",") if q.strip()]
    unknown = [q for q in names if q not in QUEUES]
    if not names or unknown:
        raise CliError(f"--queues must name some of {', '.join(QUEUES)}, got {queues!r}")
    cmd = [sys.executable, "-m", "celery", "-A", "workers.app", "worker", "--queues", ",".join(names)]
    cmd += ["--loglevel", loglevel, "--without-gossip", "--without-mingle", "-n", unique_node_name(prefix)]
    if concurrency is not None:
        if concurrency < 1:
            raise CliError(f"--concurrency must be at least 1, got {concurrency}")
        cmd += ["--concurrency", str(concurrency)]
    if beat:
        cmd.append("--beat")
    return cmd


def _worker(args: argparse.Namespace) -> int:
    from services.jobs.queue import broker_reachable, client
    from services.persistence.db import database_problem
    from services.settings import get_settings

    settings = get_settings()
    # beat keeps its schedule file there (services.jobs.queue.celery_config)
    settings.ensure_home()
    cmd = worker_command(args.queues, args.concurrency, args.beat, args.loglevel)
    down = database_problem(settings.database_url)
    if down is not None:
        raise CliError(f"cannot reach the database {_safe_url(settings.database_url)}: {down}")
    down = broker_reachable(client(settings))
    if down is not None:
        raise CliError(f"cannot reach the broker {_safe_url(settings.broker_url)}: {down}")
    if args.library:
        if not Path(args.library).is_dir():
            raise CliError(f"--library {args.library}: no such library folder")
        os.environ["POSETRELLIS_LIBRARY"] = str(Path(args.library).resolve())
    os.execv(cmd[0], cmd)
    return 0  # pragma: no cover


def _env(settings: Any) -> dict[str, str]:
    env = dict(os.environ)
    env["POSETRELLIS_HOME"] = str(settings.home)
    env["POSETRELLIS_DATABASE_URL"] = settings.database_url
    env["POSETRELLIS_BROKER_URL"] = settings.broker_url
    return env


_POOLS = itertools.count()


def start_local_workers(settings: Any, n: int, library: str | None = None) -> tuple[subprocess.Popen[bytes], Path]:
    """A local worker pool of ``n`` processes on both queues; its log goes to ``$POSETRELLIS_HOME/logs``.

    With ``library``, the pool loads it once before forking (its processes share the mapping)."""
    cmd = worker_command("frames,trajectory", n, beat=False, loglevel="INFO", prefix="local")
    logs = Path(settings.home) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    # a log of its own per pool: wait_ready looks for the pool's "ready", and a command that starts pools one
    # after the other (bench scale) found the first pool's and timed the second pool's start-up as work
    log = logs / f"worker-{os.getpid()}-{next(_POOLS)}.log"
    env = _env(settings)
    # stopped by this process once its work is done: nothing to wait for after the warm shutdown
    env["POSETRELLIS_EXIT_AT_SHUTDOWN"] = "1"
    if library:
        env["POSETRELLIS_LIBRARY"] = library
    with log.open("ab") as fh:
        proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=fh, start_new_session=True)
    return proc, log


def wait_ready(proc: subprocess.Popen[bytes], log: Path, timeout: float = 120.0) -> None:
    """Wait until a worker started by :func:`start_local_workers` says it is ready."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if b" ready." in log.read_bytes():
            return
        if proc.poll() is not None:
            raise CliError(f"the local worker pool exited with code {proc.returncode} (log: {log})")
        time.sleep(0.1)
    raise CliError(f"the local worker pool was not ready after {timeout:g} s (log: {log})")


def stop_local_workers(proc: subprocess.Popen[bytes], signalled: bool = False) -> None:
    """Stop a pool (warm shutdown: its running tasks finish first) and wait for it; ``signalled``: it was
    asked to stop already (a second SIGTERM would not hurry Celery's shutdown)."""
    if proc.poll() is not None:
        return
    if not signalled:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _run(args: argparse.Namespace) -> int:
    from services.cli.options import dotted_overrides
    from services.jobs.configure import pool_chunk_size, resolve_config
    from services.persistence.schema import upgrade_database
    from services.settings import get_settings

    if args.workers < 0:
        raise CliError(f"--workers must be 0 or more, got {args.workers}")
    marks = _Marks()
    overrides = dotted_overrides(args.set)

    def configure(chunk_size: int | None) -> Any:
        try:
            return resolve_config(
                args.config,
                overrides,
                seed=args.seed,
                chunk_size=chunk_size,
                library=args.library,
                likelihoods=args.likelihoods,
                motion=args.motion,
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None

    # a bad configuration is refused before anything is stored
    config = configure(args.chunk_size)
    settings = get_settings()
    settings.ensure_home()
    upgrade_database(settings.database_url)
    # started before the sequence is stored: its imports (seconds) run beside the storing, the job's creation
    # and this process's making of the voxel lookup and the empty scene, which its warm-up then loads
    proc, log = start_local_workers(settings, args.workers, config.library) if args.workers > 0 else (None, None)
    stopping = False
    try:
        # imported once the pool is starting (a second or more of this process's start-up)
        from tqdm import tqdm

        from services.io.files import write_json
        from services.jobs import status as job_status
        from services.jobs import submit
        from services.jobs.queue import client
        from services.jobs.runners import prepare_sequence, use_warm_cache
        from services.persistence import repositories as repo
        from services.persistence.db import transaction
        from services.persistence.storage import store_sequence

        stored = store_sequence(args.sequence, settings.sequences_dir)
        if args.chunk_size is None and args.workers > 0:
            config = configure(pool_chunk_size(stored.frame_count, args.workers))
        if config.particle_filter and not (Path(stored.path) / "groundtruth_angles.json").is_file():
            from services.pipeline.papf import NO_TRUE_POSES

            raise CliError(f"{args.sequence}: {NO_TRUE_POSES}")
        app = client(settings)
        started = time.perf_counter()
        with transaction(settings.database_url) as s:
            job_id = submit.create_job(s, submit.record_sequence(s, stored).id, config).id
        marks.mark("job created")
        with transaction(settings.database_url) as s:
            submit.enqueue(s, app, job_id)
        marks.mark("enqueued")
        if proc is not None and use_warm_cache(settings):
            # the pool is still importing: the lookup and the empty scene are made here meanwhile and kept in
            # $POSETRELLIS_HOME/cache, where the pool's warm-up (or its first chunks) waits for them and loads them
            with contextlib.suppress(ValueError, OSError):  # the job's tasks will fail it with the reason
                prepare_sequence(str(stored.path), config)
            marks.mark("prepared")
        bar = tqdm(total=1, desc=f"job {job_id}", unit="frame", file=sys.stderr, disable=None)

        def progress(status: dict[str, Any]) -> None:
            nonlocal proc, log, stopping
            total = 2 * max(status["frames_total"], 1)
            bar.total = total
            bar.n = status["frames_detected"] + status["frames_tracked"]
            bar.set_postfix_str(
                f"{status['stage']}: {status['frames_detected']} detected, {status['frames_tracked']} tracked"
            )
            bar.refresh()
            if proc is None:
                return
            if proc.poll() is not None:
                with transaction(settings.database_url) as s:
                    finished = job_status.job_status(s, job_id)["status"] in ("done", "failed")
                if finished:
                    return
                if not stopping:
                    raise CliError(
                        f"the local worker pool exited with code {proc.returncode} (log: {log}); job {job_id} is "
                        "unfinished"
                    )
                # it stopped on our word and work came back (a task retried, a message sent again): a new pool
                proc, log = start_local_workers(settings, args.workers, config.library)
                stopping = False
                marks.mark("pool started again")
            elif not stopping:
                with transaction(settings.database_url) as s:
                    stopping = repo.last_work_held(s, job_id)
                if stopping:
                    # Celery's warm shutdown takes seconds (polling loops, threads' sleeps): it goes on while the
                    # last tasks, which it lets finish, finish the job
                    proc.send_signal(signal.SIGTERM)
                    marks.mark("pool asked to stop")

        status = job_status.wait(settings, app, job_id, progress, poll=0.1, timeout=args.timeout)
        bar.close()
        marks.mark("job done")
        if status["status"] != "failed":
            # the job's result is complete in the database: written while the pool stops
            with transaction(settings.database_url) as s:
                doc = job_status.job_result(s, job_id)
            write_json(args.out, doc)
            marks.mark("result written")
    finally:
        if proc is not None:
            stop_local_workers(proc, signalled=stopping)
            marks.mark("pool stopped")
    if status["status"] == "failed":
        raise CliError(f"job {job_id} failed: {status['error']}" + (f" (worker log: {log})" if log else ""))
    s = doc["summary"]

    def fmt(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.1f}"

    print(
        f"job {job_id} ({args.config}) done in {time.perf_counter() - started:.1f} s: {s['frames']} frames, "
        f"{s['person_frames']} person-frames"
    )
    print(
        f"mean error {fmt(s['mean_error_cm'])} cm (std {fmt(s['std_error_cm'])}), "
        f"root error {fmt(s['root_mean_error_cm'])} cm, "
        f"{s['seconds_per_triplet']:.3f} s per triplet"
    )
    if s["person_frames_truth"] is not None:
        print(
            f"answered {s['answered']} of {s['person_frames_truth']} true person-frames: {s['missed']} missed "
            f"({100 * (s['miss_rate'] or 0):.1f} %), {s['false_answers']} false answers"
        )
    print(f"result written to {args.out}")
    if args.timeline:
        write_timeline(settings, [job_id], marks, "enqueued", "job done", args.workers or None, args.timeline)
    if args.debug_dir:
        for path in write_texture_debug(settings, job_id, Path(args.debug_dir)):
            print(f"wrote {path}")
    return 0


class _Marks:
    """Named moments of a command, seconds from its start (the origin of its timeline)."""

    def __init__(self) -> None:
        from services.persistence.models import utcnow

        self.origin = utcnow()
        self.t0 = time.perf_counter()
        self.at: dict[str, float] = {"start": 0.0}

    def mark(self, name: str) -> None:
        self.at[name] = time.perf_counter() - self.t0


def write_timeline(
    settings: Any, job_ids: list[int], marks: _Marks, start: str, end: str, processes: int | None, out: str
) -> None:
    """Write the jobs' timeline (:mod:`services.jobs.timeline`) to ``out`` and print each process's use of the
    window from mark ``start`` to mark ``end``."""
    from services.io.files import write_json
    from services.jobs.timeline import contention_line, process_use, spans, timeline_document, use_lines
    from services.persistence.db import transaction

    with transaction(settings.database_url) as s:
        runs = spans(s, job_ids, marks.origin)
    a, b = marks.at[start], marks.at[end]
    uses = process_use(runs, a, b, processes)
    write_json(out, timeline_document(runs, uses, marks.at))
    import resource

    # the pool has been stopped and waited for: its processes' CPU is counted among the children's
    cpu = sum(
        resource.getrusage(w).ru_utime + resource.getrusage(w).ru_stime
        for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )
    wall = time.perf_counter() - marks.t0
    phases = ", ".join(f"{name} {t:.1f}" for name, t in marks.at.items())
    print(f"timeline written to {out}; seconds from the start: {phases}")
    print(
        f"CPU of the command and its pool: {cpu:.1f} s over {wall:.1f} s ({100 * cpu / wall:.0f} %); "
        f"from {start} to {end}:"
    )
    for line in use_lines(uses, b - a):
        print(line)
    contended = contention_line(uses)
    if contended:
        print(contended)


def write_texture_debug(settings: Any, job_id: int, folder: Path) -> list[Path]:
    """The PNGs of ``--debug-dir`` (:mod:`services.jobs.texture_debug`, :mod:`services.texture.figures`)."""
    import cv2
    import numpy as np

    from services.jobs.texture_debug import job_textures
    from services.texture.figures import model_views, texture_maps

    try:
        grid, snaps = job_textures(settings, job_id)
    except ValueError as exc:
        raise CliError(f"--debug-dir: {exc}") from None
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for pid in sorted({s.person_id for s in snaps}):
        mine = [s for s in snaps if s.person_id == pid]
        maps = texture_maps(grid, [s.texture for s in mine])
        views = [model_views(grid, s.texture, s.pose, s.root) for s in mine if s.pose is not None]
        for name, img in (("texture_maps", maps), ("model_views", np.concatenate(views) if views else None)):
            if img is None:
                continue
            path = folder / f"person{pid}_{name}.png"
            if not cv2.imwrite(str(path), img):
                raise CliError(f"--debug-dir: cannot write {path}")
            written.append(path)
        frames = ", ".join(str(s.frame) for s in mine)
        (folder / f"person{pid}_frames.txt").write_text(f"rows are frames {frames}\n", encoding="utf-8")
    return written


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from services.settings import get_settings

    if not 0 < args.port < 65536:
        raise CliError(f"--port must be between 1 and 65535, got {args.port}")
    from services.jobs.queue import broker_reachable, client

    settings = get_settings()
    settings.ensure_home()
    _database(settings)
    down = broker_reachable(client(settings))
    if down is not None:
        raise CliError(f"cannot reach the broker {_safe_url(settings.broker_url)}: {down}")
    uvicorn.run("api.app:create_app", factory=True, host=args.host, port=args.port, log_level="info")
    return 0


def _users_create(args: argparse.Namespace) -> int:
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.settings import get_settings

    settings = get_settings()
    settings.ensure_home()
    _database(settings)
    with transaction(settings.database_url) as s:
        user, token = repo.create_user(s, args.name)
        print(token)
    print(f"created user {user.name!r} (id {user.id}); keep the token above, it is shown once", file=sys.stderr)
    return 0


def _database(settings: Any) -> None:
    """Bring the schema up to date, or stop with one line naming the database that does not answer."""
    from sqlalchemy.exc import OperationalError

    from services.persistence.schema import upgrade_database

    try:
        upgrade_database(settings.database_url)
    except OperationalError as exc:
        reason = str(exc.orig or exc).strip().splitlines()[0]
        raise CliError(f"cannot reach the database {_safe_url(settings.database_url)}: {reason}") from None


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _users_list(args: argparse.Namespace) -> int:
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.settings import get_settings

    settings = get_settings()
    settings.ensure_home()
    _database(settings)
    with transaction(settings.database_url) as s:
        for user, live in repo.list_users(s):
            print(f"{user.id}\t{user.name}\t{live} live token(s)\tcreated {user.created_at:%Y-%m-%d %H:%M}")
    return 0


def _users_revoke(args: argparse.Namespace) -> int:
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.settings import get_settings

    settings = get_settings()
    settings.ensure_home()
    _database(settings)
    try:
        with transaction(settings.database_url) as s:
            n = repo.revoke_user(s, args.name)
    except LookupError as exc:
        raise CliError(str(exc)) from None
    print(f"revoked {n} token(s) of user {args.name!r}")
    return 0
