"""``posetrellis bench scale``: throughput of the job pipeline with 1, 2, ... worker processes."""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from services.cli.errors import CliError


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "scale",
        help="job throughput with 1 and 2 worker processes, queue overhead, and a model of many workers",
        description=(
            "Run the s-det job on one sequence: directly (no queue), then through the job pipeline with each "
            "number of local worker processes in --workers, and print triplets per second, parallel efficiency, "
            "the queue's overhead per frame and per task, and the wall time the measured task times predict for "
            "many workers (first-come first-served chunks, then the serial trajectory stage). Uses the configured "
            "broker and database (POSETRELLIS_BROKER_URL / POSETRELLIS_DATABASE_URL), or the embedded default in a "
            "temporary POSETRELLIS_HOME."
        ),
    )
    p.add_argument("--data", required=True, help="a sequence, or a folder of sequences (the first is used)")
    p.add_argument("--workers", default="1,2", help="comma-separated numbers of worker processes (default 1,2)")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--simulate", default="1,2,4,8,16,32,64", help="worker counts for the model")
    p.add_argument("--batch", type=int, default=12, help="jobs in the modelled benchmark submission (default 12)")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.set_defaults(handler=_bench_scale)


def _counts(text: str, what: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"{what} must be comma-separated whole numbers, got {text!r}") from None
    if not out or min(out) < 1:
        raise CliError(f"{what} must be whole numbers of at least 1, got {text!r}")
    return out


def pick_sequence(data: str) -> Path:
    root = Path(data)
    if not root.exists():
        raise CliError(f"--data {data}: no such file or folder")
    if root.is_file() or (root / "calibration.json").is_file():
        return root
    subs = sorted(p for p in root.iterdir() if (p / "calibration.json").is_file())
    if not subs:
        raise CliError(f"--data {data}: no sequence (a folder with calibration.json) in it")
    return subs[0]


def _bench_scale(args: argparse.Namespace) -> int:
    from services.cli.jobs import start_local_workers, stop_local_workers, wait_ready
    from services.io.files import write_json
    from services.io.sequence import open_sequence
    from services.jobs import service
    from services.jobs.queue import client
    from services.jobs.simulate import simulate_batch, simulate_makespan
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.pipeline.config import PipelineConfig
    from services.pipeline.run import run_direct
    from services.settings import Settings

    workers = _counts(args.workers, "--workers")
    simulate = _counts(args.simulate, "--simulate")
    seq_path = pick_sequence(args.data)
    config = PipelineConfig(name="s-det", chunk_size=args.chunk_size)
    env_settings = Settings()
    tmp = None
    if env_settings.embedded_broker and not os.environ.get("POSETRELLIS_HOME"):
        tmp = tempfile.TemporaryDirectory(prefix="posetrellis-bench-")
        settings = Settings(home=Path(tmp.name))
    else:
        settings = env_settings
    settings.ensure_home()
    service.upgrade_database(settings.database_url)
    app = client(settings)

    with open_sequence(seq_path) as seq:
        frames = seq.n_frames
        start = time.perf_counter()
        run_direct(seq, config)
        direct_wall = time.perf_counter() - start
    print(
        f"sequence {seq_path} ({frames} frames), broker {settings.broker_url.split('://')[0]}, "
        f"chunk size {args.chunk_size}"
    )

    rows: list[dict[str, Any]] = []
    chunk_seconds: list[float] = []
    traj_seconds = 0.0
    for n in workers:
        job_id = service.submit(settings, seq_path, config)
        proc, log = start_local_workers(settings, n)
        try:
            wait_ready(proc, log)
            start = time.perf_counter()
            service.enqueue(settings, app, job_id)
            status = service.wait(settings, app, job_id, poll=0.05)
            wall = time.perf_counter() - start
        finally:
            stop_local_workers(proc)
        if status["status"] != "done":
            raise CliError(f"job {job_id} failed: {status['error']}")
        with transaction(settings.database_url) as s:
            chunks = [c.seconds or 0.0 for c in repo.chunks_of(s, job_id)]
        if n == workers[0]:
            chunk_seconds = chunks
            traj_seconds = float((status["timings"] or {}).get("trajectory_seconds") or 0.0)
        rows.append({"workers": n, "wall_s": wall, "triplets_per_s": frames / wall, "chunks": len(chunks)})
    base = rows[0]
    for r in rows:
        r["efficiency"] = (base["wall_s"] * base["workers"]) / (r["wall_s"] * r["workers"])
    tasks = len(chunk_seconds) + 1
    overhead_task = max(0.0, (base["wall_s"] * base["workers"] - sum(chunk_seconds) - traj_seconds) / tasks)
    overhead_frame = (base["wall_s"] * base["workers"] - direct_wall) / frames
    print(f"direct (no queue): {direct_wall:.2f} s, {frames / direct_wall:.2f} triplets/s")
    print(f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}")
    for r in rows:
        print(f"{r['workers']:>7} {r['wall_s']:>8.2f} {r['triplets_per_s']:>11.2f} {r['efficiency']:>10.2f}")
    print(
        f"queue overhead: {overhead_frame * 1000:.0f} ms per frame, {overhead_task * 1000:.0f} ms per task "
        f"(measured with {base['workers']} worker(s))"
    )
    model = []
    for w in simulate:
        t = simulate_makespan(chunk_seconds, traj_seconds, overhead_task, w)
        model.append({"workers": w, "wall_s": t, "triplets_per_s": frames / t})
    t1 = model[0]["wall_s"] * model[0]["workers"]
    print("model from the measured task times (per job of this sequence):")
    print(f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}")
    for m in model:
        m["efficiency"] = t1 / (m["wall_s"] * m["workers"])
        print(f"{m['workers']:>7} {m['wall_s']:>8.2f} {m['triplets_per_s']:>11.2f} {m['efficiency']:>10.2f}")
    print("(one job is bounded by its longest chunk and its serial trajectory stage)")
    batch = []
    jobs = [(chunk_seconds, traj_seconds)] * args.batch
    for w in simulate:
        t = simulate_batch(jobs, overhead_task, w)
        batch.append({"workers": w, "wall_s": t, "triplets_per_s": frames * args.batch / t})
    tb = batch[0]["wall_s"] * batch[0]["workers"]
    print(f"model of a benchmark submission of {args.batch} such sequences (one trajectory worker):")
    print(f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}")
    for m in batch:
        m["efficiency"] = tb / (m["wall_s"] * m["workers"])
        print(f"{m['workers']:>7} {m['wall_s']:>8.2f} {m['triplets_per_s']:>11.2f} {m['efficiency']:>10.2f}")
    if args.json:
        write_json(
            args.json,
            {
                "sequence": str(seq_path),
                "frames": frames,
                "direct_s": direct_wall,
                "measured": rows,
                "overhead_ms_per_frame": overhead_frame * 1000,
                "overhead_ms_per_task": overhead_task * 1000,
                "model": model,
                "batch_model": batch,
            },
        )
    if tmp is not None:
        tmp.cleanup()
    return 0
