"""``posetrellis library``: build and inspect exemplar libraries (paper section 3.4)."""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from services.cli.errors import CliError


def register(sub: Any) -> None:
    p = sub.add_parser("library", help="build and inspect exemplar libraries for hypothesis generation")
    lsub = p.add_subparsers(dest="library_command", metavar="ACTION", parser_class=type(p))
    lsub.required = True

    b = lsub.add_parser(
        "build",
        help="build an exemplar library (pose grid, silhouettes, clusters, template tree, thresholds)",
        description=(
            "Enumerate the discretised poses, prune impossible and self-colliding ones, render orthographic "
            "silhouettes per viewing elevation, cluster them into exemplars, organise those in a 4-level template "
            "tree and train its thresholds. Shards (then, for large builds, groups of the tree merge, level by level) "
            "are built in parallel, written beside --out and skipped when present, so an interrupted build resumes "
            "where it stopped. With --distributed they run as Celery tasks on the workers of the 'library' queue "
            "(posetrellis worker --queues library) through POSETRELLIS_BROKER_URL; --out must then be on storage "
            "that every worker reaches under the same path."
        ),
    )
    b.add_argument(
        "--preset", choices=("tiny", "default", "paper"), default="default", help="parameter preset (default: default)"
    )
    b.add_argument("--out", required=True, metavar="DIR", help="library folder to write (conventionally *.ptlib)")
    b.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    b.add_argument("--elevations", metavar="DEG,DEG", help="viewing elevations of the exemplar sets, degrees")
    b.add_argument(
        "--rig",
        metavar="CALIBRATION",
        help="choose the elevations for this rig (calibration.json or a sequence folder)",
    )
    b.add_argument("--params", metavar="JSON", help="a JSON file of library parameters overriding the preset's")
    b.add_argument(
        "--estimate",
        action="store_true",
        help="count the full pose enumeration and pruning, time one shard, and extrapolate the build "
        "instead of building",
    )
    b.add_argument("--shard", type=int, metavar="INDEX", help="build only this shard (for distributed builds)")
    b.add_argument(
        "--distributed",
        action="store_true",
        help="send the shards and merges to the Celery workers of the 'library' queue and wait (re-running "
        "submits only what is missing)",
    )
    b.add_argument(
        "--timeout", type=float, default=None, metavar="S", help="with --distributed: give up after S seconds"
    )
    b.add_argument("--keep-shards", action="store_true", help="keep the shard files after the merge")
    b.add_argument("--no-progress", action="store_true", help="no progress bars")
    b.set_defaults(handler=_build)

    i = lsub.add_parser("info", help="print a library's header: parameters, counts, thresholds, training")
    i.add_argument("path", metavar="DIR")
    i.add_argument("--verify", action="store_true", help="recompute the content hash")
    i.add_argument("--json", action="store_true", help="print the header as JSON")
    i.set_defaults(handler=_info)

    r = lsub.add_parser(
        "register",
        help="register a library under a name for jobs to use (the API's POST /v1/jobs {library: NAME})",
        description="Record a library's path, content hash and counts under NAME in the database; registering "
        "a name again points it at this library. Workers refuse a job's library when its content hash is no "
        "longer the one registered, so rebuild under a new path or register again.",
    )
    r.add_argument("path", metavar="PATH")
    r.add_argument("--name", required=True, metavar="NAME")
    r.set_defaults(handler=_register)


def _params(args: argparse.Namespace) -> Any:
    from services.hypotheses.library import LibraryParams, preset

    params = preset(args.preset)
    if args.params:
        try:
            doc = json.loads(Path(args.params).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CliError(f"--params {args.params}: {exc}") from None
        if not isinstance(doc, dict):
            raise CliError(f"--params {args.params}: expected a JSON object")
        d = params.to_dict()
        d.update(doc)
        params = LibraryParams.from_dict(d)
    if args.elevations and args.rig:
        raise CliError("give --elevations or --rig, not both")
    if args.elevations:
        try:
            els = tuple(float(x) for x in args.elevations.split(",") if x.strip())
        except ValueError:
            raise CliError(f"--elevations must be comma-separated degrees, got {args.elevations!r}") from None
        params = params.with_elevations(els)
    if args.rig:
        from services.hypotheses.rigs import elevations_for_rig
        from services.io.calibration import read_calibration

        path = Path(args.rig)
        if path.is_dir():
            path = path / "calibration.json"
        params = params.with_elevations(elevations_for_rig(read_calibration(path)))
    return params


def _build(args: argparse.Namespace) -> int:
    from services.hypotheses.pool import build_library

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    params = _params(args)
    if args.estimate:
        return _estimate(params, args)
    if args.shard is not None:
        return _one_shard(params, args)
    if args.distributed:
        return _distributed(params, args)
    t0 = time.perf_counter()
    lib = build_library(
        params, args.out, workers=args.workers, progress=not args.no_progress, keep_shards=args.keep_shards
    )
    c = lib.header["counts"]
    print(
        f"library {lib.id} ({params.preset}): {c['poses']:,} poses, {c['exemplars']:,} exemplars in "
        f"{len(lib.sets)} elevation set(s) {', '.join(f'{e:g}' for e in params.elevations_deg)} deg; "
        f"{time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    _print_sets(lib)
    return 0


def _distributed(params: Any, args: argparse.Namespace) -> int:
    from services.hypotheses.library import load_library
    from services.jobs.library import BuildFailed, build_distributed
    from services.settings import get_settings

    if args.workers is not None:
        raise CliError(
            "--workers is for local builds; with --distributed the workers are 'posetrellis worker' processes"
        )
    settings = get_settings()
    t0 = time.perf_counter()

    def said(stage: str, submitted: int, total: int) -> None:
        print(f"{stage}: submitted {submitted} of {total} to the 'library' queue", flush=True)

    try:
        done = build_distributed(
            settings,
            params,
            args.out,
            progress=not args.no_progress,
            keep_shards=args.keep_shards,
            timeout=args.timeout,
            on_stage=said,
        )
    except (BuildFailed, TimeoutError) as exc:
        raise CliError(str(exc)) from None
    lib = load_library(done.out)
    c = lib.header["counts"]
    print(
        f"library {lib.id} ({params.preset}): {c['poses']:,} poses, {c['exemplars']:,} exemplars in "
        f"{len(lib.sets)} elevation set(s); {done.shards_submitted} of {done.shards_total} shards and "
        f"{done.merge_groups_submitted} of {done.merge_groups_total} merge groups submitted; "
        f"{time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    _print_sets(lib)
    return 0


def _print_sets(lib: Any) -> None:
    for s in lib.header["elevation_sets"]:
        v = s.get("validation", {})
        grid_cm = 100 * v.get("nearest_grid_error_m", float("nan"))
        recall = (
            f", held-out: true exemplar in the best {v['n_best']} {v['true_leaf_recall']:.2f}, best pose "
            f"{100 * v['pose_error_m']:.1f} cm (nearest grid pose {grid_cm:.1f})"
            if v and v.get("pose_error_m") is not None
            else ""
        )
        print(
            f"  {s['elevation_deg']:g} deg: {s['n_exemplars']:,} exemplars, nodes per level "
            f"{s['nodes_per_level']}, thresholds {[round(t, 2) for t in s['thresholds_px'][:3]]} px{recall}"
        )


def _one_shard(params: Any, args: argparse.Namespace) -> int:
    from services.hypotheses.build import make_grid, shard_name
    from services.hypotheses.shards import node_path, prepare_folder, shard_dir, write_shard

    grid = make_grid(params)
    folder = shard_dir(args.out, params)
    try:
        plan = prepare_folder(params, folder, grid.n_poses)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not 0 <= args.shard < len(plan.shards):
        raise CliError(f"--shard must be in 0..{len(plan.shards) - 1} for these parameters, got {args.shard}")
    path = node_path(folder, shard_name(args.shard))
    t0 = time.perf_counter()
    built = write_shard(folder, args.shard, grid=grid)
    what = "built" if built else "already there"
    print(f"shard {args.shard} of {len(plan.shards)} {what} in {time.perf_counter() - t0:.1f} s -> {path}")
    return 0


def _estimate(params: Any, args: argparse.Namespace) -> int:
    """Count the full enumeration and pruning; time one shard and its merge work; extrapolate."""
    from dataclasses import replace

    import numpy as np

    from services.body.model import POSE_NAMES
    from services.hypotheses.build import (
        MergeSpec,
        ShardSpec,
        build_shard,
        count_poses,
        merge_group,
        merge_work,
        plan_build,
    )
    from services.hypotheses.grid import HEAD, TORSO_TILT, PoseGrid, body_configurations

    t0 = time.perf_counter()
    counts = count_poses(params)
    t_count = time.perf_counter() - t0
    n_sets = len(params.elevations_deg)
    print(
        f"{params.preset}: pose grid {counts['grid']:,}, anatomically plausible {counts['plausible']:,}, "
        + (f"after the pruning {'+'.join(params.pruning)} {counts['kept']:,}, " if "kept" in counts else "")
        + f"collision-free {counts['valid']:,} (enumerated and pruned in {t_count:.1f} s)"
    )
    # the sample shard comes from the grid with the torso tilt and head at their middle states (the full
    # table of a large grid need not fit in memory); the arms, which make most of the silhouettes, are the same.
    # With pruning, the kept tilt and head state nearest the middle, and the arms' masks as they are
    states = params.angle_states()
    keep = params.factor_masks()
    chosen: dict[int, int] = {}
    for pair, mask in ((TORSO_TILT, None if keep is None else keep.tilt), (HEAD, None if keep is None else keep.head)):
        shape = (len(states[pair[0]]), len(states[pair[1]]))
        mid = (shape[0] // 2) * shape[1] + shape[1] // 2
        kept = np.flatnonzero(mask) if mask is not None else np.array([mid])
        if kept.size == 0:
            raise CliError(f"the pruning keeps no state of {POSE_NAMES[pair[0]]} and {POSE_NAMES[pair[1]]}")
        at = int(kept[np.argmin(np.abs(kept - mid))])
        chosen[pair[0]], chosen[pair[1]] = divmod(at, shape[1])
        if keep is not None:
            one = np.ones(1, dtype=bool)
            keep = replace(keep, tilt=one) if pair == TORSO_TILT else replace(keep, head=one)
    for i, m in chosen.items():
        states[i] = states[i][[m]]
    cfg = body_configurations(states, tolerance=params.collision_tolerance, keep=keep)
    grid = PoseGrid(states=tuple(states), configs=cfg.states)  # type: ignore[arg-type]
    sample = min(params.shard_poses, 20000, grid.n_poses)
    start = int(np.random.default_rng(params.seed).integers(0, max(1, grid.n_poses - sample)))
    spec = ShardSpec(0, 0, start, start + sample)
    t1 = time.perf_counter()
    shard = build_shard(params, grid, spec)
    t_shard = time.perf_counter() - t1
    rate = sample / t_shard
    n_ex = len(shard["ex_pose"])
    t_merge = merge_work(params, shard)
    # one merge group of the tree: consecutive sample shards (as many as the fanout, at most 16, that fit)
    k = min(params.merge_fanout, 16, (grid.n_poses - start) // sample)
    group = None
    if k >= 2:
        t2 = time.perf_counter()
        shards = [shard] + [
            build_shard(params, grid, ShardSpec(j, 0, start + j * sample, start + (j + 1) * sample))
            for j in range(1, k)
        ]
        t_shards = time.perf_counter() - t2 + t_shard
        t3 = time.perf_counter()
        merged = merge_group(params, MergeSpec(0, 0, 1, 0, tuple(f"s{j}" for j in range(k))), shards)
        group = (k, sum(len(s["ex_pose"]) for s in shards), len(merged["ex_pose"]), t_shards, time.perf_counter() - t3)
    total_poses = counts["valid"] * n_sets
    cores = args.workers or os.cpu_count() or 1
    shard_s = total_poses / rate
    merge_in = math.ceil(total_poses * n_ex / sample)
    merge_s = t_merge / max(n_ex, 1) * merge_in
    print(
        f"one shard: {sample:,} poses in {t_shard:.1f} s ({rate:,.0f} poses/s on one core), "
        f"{n_ex:,} shard exemplars ({n_ex / sample:.3f} per pose); their merge work {t_merge:.1f} s"
    )
    if group is not None:
        k, e_in, e_out, t_s, t_g = group
        print(
            f"one merge group of {k} consecutive sample shards ({t_s:.1f} s to build): {e_in:,} shard exemplars "
            f"-> {e_out:,} ({e_out / e_in:.3f}) in {t_g:.1f} s"
        )
    plan = plan_build(params, counts["valid"])
    print(
        f"tree merge (merge_fanout {params.merge_fanout}): {len(plan.merges):,} merge groups over "
        f"{len(plan.levels)} level(s), then a final merge of {max(len(f) for f in plan.finals)} input(s) per set"
    )
    print(
        f"extrapolated (linear in the measured rates): {len(plan.shards):,} shards over "
        f"{n_sets} elevation set(s), {shard_s / 3600:.1f} core-hours = {shard_s / cores / 3600:.1f} h on {cores} "
        f"core(s); about {merge_in:,} shard exemplars enter the first merge level, {merge_s / 3600:.1f} h of merge "
        "work at that level (at least: nearest neighbours and k-means grow faster than linearly)"
    )
    return 0


def _register(args: argparse.Namespace) -> int:
    from services.jobs import registry
    from services.persistence.db import transaction
    from services.persistence.schema import upgrade_database
    from services.settings import get_settings

    settings = get_settings()
    settings.ensure_home()
    upgrade_database(settings.database_url)
    with transaction(settings.database_url) as s:
        lib = registry.register(s, args.path, args.name)
        print(f"registered library {lib.name!r}: {lib.content_hash[:16]}, {lib.poses:,} poses, {lib.path}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from services.hypotheses.library import load_library
    from services.io.library import read_header

    header = read_header(args.path)
    if args.verify:
        load_library(args.path, verify=True)
    if args.json:
        print(json.dumps(header, indent=2))
        return 0
    c = header["counts"]
    p = header["params"]
    print(
        f"library {header['content_hash'][:16]} ({p['preset']}, format {header['format_version']})"
        + (" - content hash verified" if args.verify else "")
    )
    print(
        f"  {c['poses']:,} poses ({c['headings']} headings x {c['body_configurations']:,} body configurations), "
        f"{c['exemplars']:,} exemplars, {p['pixels_per_metre']:g} px/m"
    )
    for s in header["elevation_sets"]:
        v = s.get("validation", {})
        print(
            f"  {s['elevation_deg']:g} deg: {s['n_exemplars']:,} exemplars, nodes per level {s['nodes_per_level']}, "
            f"thresholds {[round(t, 2) for t in s['thresholds_px'][:3]]} px"
            + (
                f", held-out: true exemplar in the best {v['n_best']} {v['true_leaf_recall']:.2f}, best pose "
                f"{100 * v['pose_error_m']:.1f} cm"
                if v and v.get("pose_error_m") is not None
                else ""
            )
        )
    if "build" in header:
        b = header["build"]
        print(f"  built in {b['seconds_total']:.0f} s with {b['workers']} worker(s)")
    return 0
