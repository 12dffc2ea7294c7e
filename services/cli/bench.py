"""``posetrellis bench``: benchmark commands that print figures (speed, accuracy)."""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from services.cli.errors import CliError


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks that print figures")
    bsub = p.add_subparsers(dest="bench_command", metavar="BENCH", parser_class=type(p))
    bsub.required = True
    _register_render(bsub)
    for module in _extra_benchmarks():
        module.register_bench(bsub)


def _extra_benchmarks() -> list[Any]:
    """Benchmarks of the pipeline stages, each a module with ``register_bench(bench_subparsers)``."""
    from services.cli import bench_hypotheses, bench_preprocess, bench_scale, bench_verify

    return [bench_preprocess, bench_hypotheses, bench_verify, bench_scale]


def _register_render(bsub: Any) -> None:
    r = bsub.add_parser(
        "render",
        help="model rendering speed: silhouettes per second on one core",
        description=(
            "Render the 13-DOF superquadric model in random plausible poses and print silhouettes per second "
            "on one core: perspective at 640x480 (default rig, person in the middle of the floor) and "
            "orthographic at exemplar sizes; also label masks with edges, and collision checks per second."
        ),
    )
    r.add_argument("--seconds", type=float, default=2.0, help="time spent on each measurement (default 2)")
    r.add_argument("--seed", type=int, default=0, help="random seed of the poses (default 0)")
    r.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    r.set_defaults(handler=_bench_render)


def _rate(fn: Any, seconds: float) -> float:
    fn(0)
    n, start = 0, time.perf_counter()
    while True:
        fn(n)
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n / elapsed


def _bench_render(args: argparse.Namespace) -> int:
    from services.body.model import DEFAULT_BODY, DEFAULT_LIMITS, anatomically_plausible, self_collisions
    from services.geometry.camera import OrthographicCamera
    from services.geometry.rigs import default_rig
    from services.render.model import ModelRenderer

    if not args.seconds > 0:
        raise CliError(f"--seconds must be positive, got {args.seconds}")
    rng = np.random.default_rng(args.seed)
    cand = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(4000, 13))
    poses = cand[anatomically_plausible(cand) & ~self_collisions(cand, DEFAULT_BODY)][:500]
    renderer = ModelRenderer(DEFAULT_BODY)
    cam = default_rig().cameras[1]
    root = np.array([0.0, 0.0, 1.2])
    rows: list[dict[str, Any]] = []

    def add(what: str, size: str, rate: float) -> None:
        rows.append({"what": what, "size": size, "per_second": round(rate, 1)})

    add(
        "perspective silhouette",
        f"{cam.width}x{cam.height}",
        _rate(lambda i: renderer.render(cam, poses[i % len(poses)], root).silhouette, args.seconds),
    )
    add(
        "perspective labels+edges",
        f"{cam.width}x{cam.height}",
        _rate(lambda i: renderer.render(cam, poses[i % len(poses)], root).edges(internal=True), args.seconds),
    )
    for w, h in ((64, 96), (128, 192)):
        view = OrthographicCamera.from_angles(0.0, np.deg2rad(20), h / 2.2, w, h, (w - 1) / 2, (h - 1) / 2)
        add(
            "orthographic silhouette",
            f"{w}x{h}",
            _rate(lambda i, v=view: renderer.render_orthographic(v, poses[i % len(poses)]).silhouette, args.seconds),
        )
    batch = 200
    coll = _rate(lambda i: self_collisions(cand[(i * batch) % 3800 :][:batch], DEFAULT_BODY), args.seconds) * batch
    add("collision checks (poses)", "-", coll)

    print(f"{'measurement':<28} {'size':>9} {'per second':>11}")
    for r in rows:
        print(f"{r['what']:<28} {r['size']:>9} {r['per_second']:>11.1f}")
    print(f"(one core, {len(renderer.mesh.faces)} triangles, {args.seconds:g} s per measurement, seed {args.seed})")
    if args.json:
        from services.io.files import write_json

        write_json(args.json, {"rows": rows, "triangles": len(renderer.mesh.faces), "seed": args.seed})
    return 0
