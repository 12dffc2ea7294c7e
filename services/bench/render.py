"""Model rendering speed: silhouettes per second on one core (``posetrellis bench render``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from services.bench.report import BenchReport


def rate(fn: Callable[..., Any], seconds: float) -> float:
    """Calls of ``fn(i)`` per second (``i = 0, 1, ...``) over at least ``seconds``, after one call to warm up."""
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    fn(0)
    n, start = 0, time.perf_counter()
    while True:
        fn(n)
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n / elapsed


def bench_render(seconds: float = 2.0, seed: int = 0) -> BenchReport:
    """Render the 13-DOF model in random plausible poses and measure silhouettes, label masks and collision checks.

    Parameters
    ----------
    seconds : float
        Time spent on each measurement.
    seed : int
        Seed of the random poses.

    Returns
    -------
    BenchReport
        ``document``: ``rows`` (``what``, ``size``, ``per_second``), ``triangles``, ``seed``.
    """
    from services.body.model import DEFAULT_BODY, DEFAULT_LIMITS, anatomically_plausible, self_collisions
    from services.geometry.camera import OrthographicCamera
    from services.geometry.rigs import default_rig
    from services.render.model import ModelRenderer

    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    rng = np.random.default_rng(seed)
    cand = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(4000, 13))
    poses = cand[anatomically_plausible(cand) & ~self_collisions(cand, DEFAULT_BODY)][:500]
    renderer = ModelRenderer(DEFAULT_BODY)
    cam = default_rig().cameras[1]
    root = np.array([0.0, 0.0, 1.2])
    rows: list[dict[str, Any]] = []

    def add(what: str, size: str, per_second: float) -> None:
        rows.append({"what": what, "size": size, "per_second": round(per_second, 1)})

    add(
        "perspective silhouette",
        f"{cam.width}x{cam.height}",
        rate(lambda i: renderer.render(cam, poses[i % len(poses)], root).silhouette, seconds),
    )
    add(
        "perspective labels+edges",
        f"{cam.width}x{cam.height}",
        rate(lambda i: renderer.render(cam, poses[i % len(poses)], root).edges(internal=True), seconds),
    )
    for w, h in ((64, 96), (128, 192)):
        view = OrthographicCamera.from_angles(0.0, np.deg2rad(20), h / 2.2, w, h, (w - 1) / 2, (h - 1) / 2)
        add(
            "orthographic silhouette",
            f"{w}x{h}",
            rate(lambda i, v=view: renderer.render_orthographic(v, poses[i % len(poses)]).silhouette, seconds),
        )
    batch = 200
    coll = rate(lambda i: self_collisions(cand[(i * batch) % 3800 :][:batch], DEFAULT_BODY), seconds) * batch
    add("collision checks (poses)", "-", coll)
    triangles = len(renderer.mesh.faces)
    return BenchReport(
        render_lines(rows, triangles, seconds, seed), {"rows": rows, "triangles": triangles, "seed": seed}
    )


def render_lines(rows: list[dict[str, Any]], triangles: int, seconds: float, seed: int) -> tuple[str, ...]:
    """The printed table of :func:`bench_render`."""
    out = [f"{'measurement':<28} {'size':>9} {'per second':>11}"]
    out += [f"{r['what']:<28} {r['size']:>9} {r['per_second']:>11.1f}" for r in rows]
    out.append(f"(one core, {triangles} triangles, {seconds:g} s per measurement, seed {seed})")
    return tuple(out)
