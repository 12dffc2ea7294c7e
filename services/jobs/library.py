"""Exemplar library builds on Celery workers (``posetrellis library build --distributed``).

The units of work are those of :func:`services.hypotheses.pool.build_library`, with the same
functions (:mod:`services.hypotheses.shards`): the shards (task ``posetrellis.library_shard``), the
groups of the tree merge level by level (``posetrellis.library_merge_group``), and the final merge
that writes the library (``posetrellis.library_merge``), all on the queue ``library``
(``posetrellis worker --queues library``). Each unit writes its file atomically into the shard
folder and does nothing when the file is there, so a message delivered twice, a worker killed
mid-task (late acknowledgement) or a re-run of the whole build redoes nothing that is done: a
re-run submits only the missing units.

The client writes the build's parameters once into the shard folder (``build.json``, atomically,
:func:`services.hypotheses.shards.prepare_folder`); a task message carries only the folder and a
unit's index (the final merge: the folder, the library's path and the request), and the task reads
the parameters there. The shard folder (beside the library, ``<out>.shards/<params hash>/``) and the
library's own path are sent as absolute paths: they must be on storage that every worker reaches
under the same path (a shared filesystem).

There is no result backend: :func:`build_distributed` watches the shard folder. A unit that fails
for good leaves ``failed-<kind>-<index>.txt`` there with the reason, which the waiting client
reports; a unit that does not arrive within ``resend_after`` seconds of the last progress (a lost
message) is sent again.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from celery import Celery

from services.hypotheses.build import count_poses, shard_name
from services.hypotheses.library import LibraryParams
from services.hypotheses.shards import (
    node_ok,
    node_path,
    prepare_folder,
    shard_dir,
    write_library,
    write_merge,
    write_shard,
)
from services.io.files import FormatError, atomic_write_bytes
from services.io.library import read_header
from services.jobs.queue import (
    LIBRARY_GROUP_TASK,
    LIBRARY_MERGE_TASK,
    LIBRARY_QUEUE,
    LIBRARY_SHARD_TASK,
    client,
)
from services.jobs.runners import worker_name
from services.settings import Settings


# -- what the tasks run (on a worker) --------------------------------------------------------------------
def run_shard(folder: str, index: int) -> int:
    """Build shard ``index`` of the build in ``folder`` (its parameters are there) unless it is done."""
    write_shard(folder, index)
    return index


def run_merge_group(folder: str, index: int) -> int:
    """Merge group ``index`` of the tree merge (its inputs must be in ``folder``) unless it is there."""
    write_merge(folder, index)
    return index


def run_merge(folder: str, out: str, request: str, build: dict[str, Any], keep_shards: bool) -> str:
    """The final merge: writes the library to ``out`` unless this request already did; returns its content hash."""
    done = _finished(out, request)
    if done is not None:
        return done
    b = dict(build, request=request, merged_by=worker_name())
    header = write_library(folder, out, build=b, keep_shards=keep_shards)
    return str(header["content_hash"])


def failure_path(folder: str | os.PathLike[str], kind: str, index: int) -> Path:
    """Where a unit that failed for good leaves its reason (``kind``: shard, group or merge)."""
    return Path(folder) / f"failed-{kind}-{index}.txt"


def record_failure(folder: str, kind: str, index: int, reason: str) -> None:
    """Leave the reason of a failed unit in the shard folder for the waiting client."""
    if Path(folder).is_dir():
        atomic_write_bytes(failure_path(folder, kind, index), reason.encode("utf-8", "replace"))


def _finished(out: str | os.PathLike[str], request: str) -> str | None:
    try:
        header = read_header(out)
    except (FormatError, OSError, KeyError, ValueError):
        return None
    if header.get("build", {}).get("request") == request:
        return str(header["content_hash"])
    return None


# -- the client ------------------------------------------------------------------------------------------
@dataclass
class DistributedBuild:
    """What :func:`build_distributed` did: the library and how many units it had to send."""

    out: Path
    content_hash: str
    shards_total: int
    shards_submitted: int
    merge_groups_total: int
    merge_groups_submitted: int
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Unit:
    kind: str  # shard, group
    index: int
    name: str


class BuildFailed(RuntimeError):
    """A unit of the build failed for good on a worker (the message names it and the reason)."""


def build_distributed(
    settings: Settings,
    params: LibraryParams,
    out: str | os.PathLike[str],
    app: Celery | None = None,
    progress: bool = True,
    keep_shards: bool = False,
    poll: float = 0.5,
    timeout: float | None = None,
    resend_after: float | None = None,
    on_stage: Callable[[str, int, int], None] | None = None,
) -> DistributedBuild:
    """Build a library on the Celery workers of the ``library`` queue, resuming from what is on disk.

    Parameters
    ----------
    settings : Settings
        The broker to send to (``POSETRELLIS_BROKER_URL``).
    params : LibraryParams
    out : path of the library folder, on storage shared with every worker
    app : Celery, optional
        A client app (default: :func:`services.jobs.queue.client` of ``settings``).
    progress : bool
        tqdm progress bars on stderr (units done per stage).
    keep_shards : bool
        Keep the shard folder after the final merge.
    poll : float
        Seconds between looks at the shard folder.
    timeout : float, optional
        Give up (``TimeoutError``) after this many seconds.
    resend_after : float, optional
        Send the missing units of a stage again when none has arrived for this long (lost
        messages). Default: ``settings.stall_seconds`` or three times the longest wait between
        two arrivals in the stage, whichever is longer. The final merge is sent again only when
        this is given.
    on_stage : callable, optional
        Called with ``(stage, submitted, total)`` when a stage's units have been sent.

    Returns
    -------
    DistributedBuild
    """
    from tqdm import tqdm

    t0 = time.monotonic()
    out_path = Path(out).resolve()
    folder = shard_dir(out_path, params)
    plan = prepare_folder(params, folder, count_poses(params)["valid"])
    app = app if app is not None else client(settings)
    request = uuid.uuid4().hex
    deadline = None if timeout is None else t0 + timeout
    stages: list[tuple[str, list[_Unit]]] = [
        ("library shards", [_Unit("shard", s.index, shard_name(s.index)) for s in plan.shards])
    ]
    for k, level in enumerate(plan.levels):
        stages.append((f"library merge level {k + 1}", [_Unit("group", m.index, m.name) for m in level]))
    submitted = {"shard": 0, "group": 0}
    seconds: dict[str, float] = {}
    for stage, units in stages:
        t_stage = time.monotonic()
        missing = [u for u in units if not node_ok(node_path(folder, u.name))]
        for u in missing:
            failure_path(folder, u.kind, u.index).unlink(missing_ok=True)
            _send(app, u, folder)
        submitted[units[0].kind] += len(missing)
        if on_stage is not None:
            on_stage(stage, len(missing), len(units))
        with tqdm(
            total=len(units), initial=len(units) - len(missing), desc=stage, unit="unit", disable=not progress
        ) as bar:
            _wait_units(app, missing, folder, bar, settings, poll, deadline, resend_after)
        seconds[stage] = round(time.monotonic() - t_stage, 2)
    build = {
        "mode": "celery",
        "broker": settings.broker_url.split("://", 1)[0],
        "shards_total": len(plan.shards),
        "shards_submitted": submitted["shard"],
        "merge_groups_total": len(plan.merges),
        "merge_groups_submitted": submitted["group"],
        "seconds_stages": seconds,
        "seconds_before_merge": time.monotonic() - t0,
    }
    if progress:
        tqdm.write("library final merge (tree, thresholds) on a worker")
    t_final = time.monotonic()
    failure_path(folder, "merge", 0).unlink(missing_ok=True)
    args = [str(folder), str(out_path), request, build, keep_shards]
    app.send_task(LIBRARY_MERGE_TASK, args=args, queue=LIBRARY_QUEUE)
    content_hash = _wait_final(app, args, out_path, folder, request, settings, poll, deadline, resend_after)
    seconds["final merge"] = round(time.monotonic() - t_final, 2)
    if not keep_shards:
        # the worker removes it after writing the library; so does this side, which saw the library
        shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            folder.parent.rmdir()
    return DistributedBuild(
        out=out_path,
        content_hash=content_hash,
        shards_total=len(plan.shards),
        shards_submitted=submitted["shard"],
        merge_groups_total=len(plan.merges),
        merge_groups_submitted=submitted["group"],
        seconds=seconds,
    )


def _send(app: Celery, unit: _Unit, folder: Path) -> None:
    name = LIBRARY_SHARD_TASK if unit.kind == "shard" else LIBRARY_GROUP_TASK
    app.send_task(name, args=[str(folder), unit.index], queue=LIBRARY_QUEUE)


def _check_failed(folder: Path, units: list[_Unit] | None) -> None:
    """Raise :class:`BuildFailed` for the first of ``units`` (None: the final merge) that failed for good."""
    named = [(u.kind, u.index, u.name) for u in units] if units is not None else [("merge", 0, "final merge")]
    for kind, index, what in named:
        path = failure_path(folder, kind, index)
        if path.exists():
            reason = path.read_text(encoding="utf-8", errors="replace").strip()
            raise BuildFailed(f"library build: {what} failed on a worker: {reason}")


def _resend_interval(settings: Settings, slowest: float, resend_after: float | None) -> float:
    if resend_after is not None:
        return resend_after
    return max(settings.stall_seconds, 3.0 * slowest)


def _wait_units(
    app: Celery,
    units: list[_Unit],
    folder: Path,
    bar: Any,
    settings: Settings,
    poll: float,
    deadline: float | None,
    resend_after: float | None,
) -> None:
    """Until every unit's file is there: progress, failures, re-sending after a stall."""
    pending = list(units)
    last = time.monotonic()
    slowest = 0.0
    while pending:
        # files appear by an atomic rename: existing means complete
        arrived = [u for u in pending if node_path(folder, u.name).is_file()]
        if arrived:
            now = time.monotonic()
            slowest = max(slowest, now - last)
            last = now
            bar.update(len(arrived))
            pending = [u for u in pending if u not in arrived]
            continue
        _check_failed(folder, pending)
        now = time.monotonic()
        if deadline is not None and now > deadline:
            raise TimeoutError(f"library build: {len(pending)} unit(s) not done in time, e.g. {pending[0].name}")
        if now - last > _resend_interval(settings, slowest, resend_after):
            for u in pending:
                _send(app, u, folder)
            last = now
        time.sleep(poll)


def _wait_final(
    app: Celery,
    args: list[Any],
    out: Path,
    folder: Path,
    request: str,
    settings: Settings,
    poll: float,
    deadline: float | None,
    resend_after: float | None,
) -> str:
    last = time.monotonic()
    while True:
        done = _finished(out, request)
        if done is not None:
            return done
        _check_failed(folder, None)
        now = time.monotonic()
        if deadline is not None and now > deadline:
            raise TimeoutError("library build: the final merge was not done in time")
        # the final merge of a large build runs for hours: sent again only when asked to
        if resend_after is not None and now - last > resend_after and folder.is_dir():
            app.send_task(LIBRARY_MERGE_TASK, args=args, queue=LIBRARY_QUEUE)
            last = now
        time.sleep(poll)
