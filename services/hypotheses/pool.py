"""Local library builds: the units of :mod:`services.hypotheses.shards` in a process pool on this machine.

:func:`build_library` enumerates the pose grid once, prepares the shard folder
(``<out>.shards/<params hash>/``), runs the missing shards, then the missing merge groups level by
level, in spawned worker processes that each receive the grid once and then only the folder and a
unit's index; shows progress bars; and ends with the final merge and the atomic write of the
library folder. A unit whose file is there is skipped, so an interrupted build resumes. The same
units on Celery workers: :mod:`services.jobs.library`.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import platform
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.hypotheses.build import make_grid, shard_name
from services.hypotheses.grid import PoseGrid
from services.hypotheses.library import Library, LibraryParams, load_library
from services.hypotheses.shards import (
    node_ok,
    node_path,
    prepare_folder,
    shard_dir,
    write_library,
    write_merge,
    write_shard,
)
from services.threads import THREAD_VARIABLES

_WORKER_GRID: PoseGrid | None = None


def _init_worker(states: tuple[NDArray[np.float64], ...], configs: NDArray[np.uint8]) -> None:
    global _WORKER_GRID
    import cv2

    cv2.setNumThreads(1)
    _WORKER_GRID = PoseGrid(states=states, configs=configs)


def _run_shard(folder: str, index: int) -> int:
    if _WORKER_GRID is None:
        raise RuntimeError("worker not initialised")
    write_shard(folder, index, grid=_WORKER_GRID)
    return index


def _run_merge(folder: str, index: int) -> int:
    write_merge(folder, index)
    return index


@contextlib.contextmanager
def _single_threaded_children() -> Any:
    """Spawned workers start with one BLAS / OpenMP thread each (the pool is the parallelism)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: "1" for k in THREAD_VARIABLES})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_units(
    pool: ProcessPoolExecutor | None,
    fn: Callable[[str, int], int],
    folder: Path,
    indices: list[int],
    bar: Any,
    on_done: Callable[[int], None] | None = None,
) -> None:
    """Run independent units (one level of the build) in the pool, or here without one."""
    if pool is None:
        for i in indices:
            fn(str(folder), i)
            bar.update(1)
            if on_done:
                on_done(i)
        return
    pending: set[Future[int]] = {pool.submit(fn, str(folder), i) for i in indices}
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                idx = f.result()
                bar.update(1)
                if on_done:
                    on_done(idx)
    except BaseException:
        for f in pending:
            f.cancel()
        raise


def build_library(
    params: LibraryParams,
    out: str | os.PathLike[str],
    workers: int | None = None,
    progress: bool = True,
    keep_shards: bool = False,
    on_shard: Callable[[int], None] | None = None,
) -> Library:
    """Build a library into the folder ``out`` (atomically), resuming from shards and merged groups on disk.

    Parameters
    ----------
    params : LibraryParams
    out : path of the library folder
    workers : int, optional
        Processes for the shards and merge groups (default: all cores); 1 builds in this process.
    progress : bool
        Show tqdm progress bars on stderr.
    keep_shards : bool
        Keep the shard folder after a successful build.
    on_shard : callable, optional
        Called with each shard's index once it is on disk (in this process).
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    grid = make_grid(params)
    t_grid = time.perf_counter() - t0
    folder = shard_dir(out, params)
    plan = prepare_folder(params, folder, grid.n_poses)
    todo = [s.index for s in plan.shards if not node_ok(node_path(folder, shard_name(s.index)))]
    merges_todo = sum(not node_ok(node_path(folder, m.name)) for m in plan.merges)
    n_workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
    shard_bar = tqdm(
        total=len(plan.shards),
        initial=len(plan.shards) - len(todo),
        desc="library shards",
        unit="shard",
        disable=not progress,
    )
    t1 = time.perf_counter()
    t_shards = 0.0
    with contextlib.ExitStack() as stack:
        pool: ProcessPoolExecutor | None = None
        if n_workers == 1 or len(todo) + merges_todo <= 1:
            _init_worker(grid.states, grid.configs)
        else:
            stack.enter_context(_single_threaded_children())
            pool = stack.enter_context(
                ProcessPoolExecutor(
                    max_workers=n_workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(grid.states, grid.configs),
                )
            )
        with shard_bar:
            _run_units(pool, _run_shard, folder, todo, shard_bar, on_shard)
        t_shards = time.perf_counter() - t1
        if plan.merges:
            merge_bar = tqdm(
                total=len(plan.merges),
                initial=len(plan.merges) - merges_todo,
                desc="library merge groups",
                unit="group",
                disable=not progress,
            )
            with merge_bar:
                for level in plan.levels:
                    mine = [m.index for m in level if not node_ok(node_path(folder, m.name))]
                    _run_units(pool, _run_merge, folder, mine, merge_bar)
    t_groups = time.perf_counter() - t1 - t_shards
    build = {
        "seconds_enumerate": round(t_grid, 2),
        "seconds_shards": round(t_shards, 2),
        "shards_built": len(todo),
        "shards_total": len(plan.shards),
        "seconds_merge_groups": round(t_groups, 2),
        "merge_groups_built": merges_todo,
        "merge_groups_total": len(plan.merges),
        "workers": n_workers,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    build["seconds_before_merge"] = time.perf_counter() - t0
    write_library(
        folder,
        out,
        build=build,
        keep_shards=keep_shards,
        grid=grid,
        progress=(lambda m: tqdm.write(m)) if progress else None,
    )
    return load_library(out)
