"""Per-level tree thresholds from training data, so that the true pose's branch survives.

Training samples are perspective renders of the body model (:class:`services.render.model.ModelRenderer`)
in poses near the grid: a random grid pose with every angle perturbed uniformly by up to half its
state spacing (angles with a single state by up to :data:`SINGLE_STATE_JITTER_DEG`), kept when
plausible and collision-free. The camera is at a random distance and at the elevation set's
elevation give or take half the spacing between sets; the body is scaled by up to
:data:`BODY_SCALE_JITTER`; the root estimate is off by Gaussian noise; the edges are the silhouette
contour plus internal occlusion edges, with a few edge stretches removed and a few clutter segments
added. Each sample goes through the same canvas as real views (:func:`services.hypotheses.matching.make_canvas`).

The *true leaf* of a sample is the exemplar that groups the grid pose nearest to the sample's pose
(L2 over the 8 joint locations of Eq. 8). For each thresholded level the distance recorded is that
of the true leaf's ancestor at the grid position of the level nearest to the true reference point
(the positions the traversal visits there); the level's threshold is a quantile of these. Held-out
samples then measure the real traversal: how often the true leaf is among the ``N`` best.

*Scene samples* (:func:`scene_sample`) are the same records made from real pre-processed views of
training scenes instead of renders: the canvas is the one single-view matching builds from the
pre-processing's edges and root estimate (:func:`services.hypotheses.candidates.person_views`), the
true pose is the scene's ground truth turned to the view's relative heading. Thresholds trained on
them (``posetrellis fit thresholds``) account for what renders lack: clutter, broken and doubled
edges, masks that bleed into the background, actors whose proportions differ from the model's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from services.body.model import (
    DEFAULT_BODY,
    DEFAULT_LIMITS,
    anatomically_plausible,
    forward_kinematics,
    joint_distance,
    self_collisions,
    wrap_angle,
)
from services.geometry.camera import Camera
from services.hypotheses.chamfer import score_pairs
from services.hypotheses.grid import PoseGrid
from services.hypotheses.library import ElevationSet, Library
from services.hypotheses.matching import Canvas, make_canvas, match_canvas
from services.hypotheses.tree import grid_offsets
from services.render.model import ModelRenderer

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SINGLE_STATE_JITTER_DEG = 6.0
BODY_SCALE_JITTER = 0.06
TRAIN_FOCAL_PX = 555.0


def pose_index(grid: PoseGrid, batch: int = 50000) -> cKDTree:
    """KD-tree over the 24-vector of joint locations of every grid pose (roots at the origin)."""
    feats = np.empty((grid.n_poses, 24), dtype=np.float32)
    for s in range(0, grid.n_poses, batch):
        ids = np.arange(s, min(s + batch, grid.n_poses))
        feats[s : s + len(ids)] = forward_kinematics(grid.poses(ids)).reshape(len(ids), 24)
    return cKDTree(feats)


def _state_spacing(grid: PoseGrid) -> FloatArray:
    out = np.zeros(len(grid.states))
    for i, s in enumerate(grid.states):
        if i == 0:
            out[i] = grid.phi_step
        elif len(s) > 1:
            out[i] = float(np.min(np.diff(np.sort(s))))
        else:
            out[i] = 0.0
    return out


def perturbed_poses(grid: PoseGrid, n: int, rng: np.random.Generator) -> FloatArray:
    """``n`` plausible, collision-free poses near random grid poses (see the module docstring)."""
    half = _state_spacing(grid) / 2
    half[half == 0] = math.radians(SINGLE_STATE_JITTER_DEG)
    out: list[FloatArray] = []
    while sum(len(o) for o in out) < n:
        ids = rng.integers(0, grid.n_poses, size=2 * n)
        P = grid.poses(ids) + rng.uniform(-1, 1, size=(2 * n, len(half))) * half
        P[:, 1:] = np.clip(P[:, 1:], DEFAULT_LIMITS[1:, 0], DEFAULT_LIMITS[1:, 1])
        ok = anatomically_plausible(P) & ~self_collisions(P)
        out.append(P[ok])
    return np.concatenate(out)[:n]


@dataclass(frozen=True, eq=False)
class Sample:
    """One training or validation view."""

    canvas: Canvas
    true_xy: FloatArray
    true_leaf: int
    pose: FloatArray


def _edges_with_noise(edges: NDArray[np.bool_], ppm: float, rng: np.random.Generator) -> NDArray[np.bool_]:
    e = edges.copy()
    ys, xs = np.nonzero(e)
    if len(xs) == 0:
        return e
    h, w = e.shape
    for _ in range(int(rng.integers(0, 4))):
        k = int(rng.integers(len(xs)))
        r = int(max(1, rng.uniform(0.04, 0.10) * ppm))
        cv2.circle(e.view(np.uint8), (int(xs[k]), int(ys[k])), r, 0, -1)
    img = e.astype(np.uint8)
    for _ in range(int(rng.integers(0, 6))):
        x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
        a, length = rng.uniform(0, np.pi), rng.uniform(0.1, 0.4) * ppm
        x1, y1 = x0 + length * np.cos(a), y0 + length * np.sin(a)
        cv2.line(img, (int(x0), int(y0)), (int(x1), int(y1)), 1, 1)
    out: NDArray[np.bool_] = img > 0
    return out


def make_samples(
    library: Library, eset: ElevationSet, index: cKDTree, n: int, seed: int, spacing: float
) -> list[Sample]:
    """``n`` rendered samples for one elevation set (see the module docstring)."""
    params = library.params
    rng = np.random.default_rng([seed, eset.index, 7])
    poses = perturbed_poses(library.grid, n, rng)
    scales = (1.0 - BODY_SCALE_JITTER, 1.0, 1.0 + BODY_SCALE_JITTER)
    renderers = [ModelRenderer(DEFAULT_BODY.scaled(s)) for s in scales]
    samples = []
    near, far = params.train_distance_m
    for i, pose in enumerate(poses):
        dist = rng.uniform(near, far)
        el = eset.elevation + rng.uniform(-0.5, 0.5) * spacing
        eye = dist * np.array([math.cos(el), 0.0, math.sin(el)])
        target = rng.normal(0.0, 0.1, size=3)
        cam = Camera.look_at("train", eye=eye, target=target, width=640, height=480, fx=TRAIN_FOCAL_PX)
        root = np.zeros(3)
        r = renderers[i % len(renderers)]
        u = cam.project(root)[0]
        ppm = TRAIN_FOCAL_PX / float(np.linalg.norm(eye - root))
        half = int(1.1 * ppm)
        roi = (int(u[0]) - half, int(u[1]) - half, 2 * half, 2 * half)
        rendering = r.render(cam, pose, root, roi=roi)
        edges = _edges_with_noise(rendering.edges(internal=True), ppm, rng)
        ys, xs = np.nonzero(edges)
        uv = np.stack([xs + roi[0], ys + roi[1]], axis=1).astype(np.float64)
        estimate = root + rng.normal(0.0, params.train_root_noise_m, size=3)
        canvas = make_canvas(uv, cam, estimate, library, radius_m=_search_radius_m(params), elevation_set=eset)
        true_xy = canvas.to_canvas(u[None])[0]
        feat = forward_kinematics(pose).reshape(1, 24)
        _, nearest = index.query(feat, k=1)
        leaf = int(eset.pose_exemplar[int(np.asarray(nearest).ravel()[0])])
        samples.append(Sample(canvas=canvas, true_xy=true_xy, true_leaf=leaf, pose=pose))
    return samples


def _search_radius_m(params: Any) -> float:
    """The search radius the training assumes: three root-noise deviations, at least 0.1 m."""
    return max(0.1, 3.0 * float(params.train_root_noise_m))


def ancestors(eset: ElevationSet, parents: IntArray, leaf: int) -> IntArray:
    """Node ids from the root down to the leaf's node."""
    node = int(eset.level_ptr[3] + leaf)
    path = [node]
    while parents[node] >= 0:
        node = int(parents[node])
        path.append(node)
    return np.array(path[::-1], dtype=np.int64)


def level_distances(library: Library, eset: ElevationSet, parents: IntArray, samples: list[Sample]) -> FloatArray:
    """(n, 4) distance of the true leaf's ancestor at each level (``nan`` where out of reach)."""
    params = library.params
    steps = params.level_steps_px
    out = np.full((len(samples), len(steps)), np.nan)
    for i, s in enumerate(samples):
        path = ancestors(eset, parents, s.true_leaf)
        c = np.asarray(s.canvas.centre, dtype=np.float64)
        rel = s.true_xy - c
        lim = np.array([grid_offsets(r, steps[0])[-1] + sum(steps[1:]) for r in s.canvas.radius])
        if np.any(np.abs(rel) > lim):
            continue
        for level, node in enumerate(path):
            st = steps[level]
            kx = sorted({math.floor(rel[0] / st), math.ceil(rel[0] / st)})
            ky = sorted({math.floor(rel[1] / st), math.ceil(rel[1] / st)})
            xs = np.array([int(c[0]) + k * st for k in kx for _ in ky], dtype=np.int64)
            ys = np.array([int(c[1]) + k * st for _ in kx for k in ky], dtype=np.int64)
            tpl = np.full(len(xs), eset.node_tpl[node], dtype=np.int64)
            d = score_pairs(s.canvas.dt, eset.tpl_ptr, eset.tpl_pts, tpl, xs, ys, params.tau_px)
            out[i, level] = float(d.min())
    return out


def thresholds_from(distances: FloatArray, quantile: float, margin: float) -> FloatArray:
    """Per-level thresholds: the ``quantile`` of each thresholded level's distances, times ``1 + margin``."""
    levels = distances.shape[1]
    out = np.full(levels, np.inf)
    ok = ~np.isnan(distances[:, 0])
    for level in range(levels - 1):
        out[level] = float(np.quantile(distances[ok, level], quantile)) * (1.0 + margin)
    return out


def validate(
    library: Library, eset: ElevationSet, samples: list[Sample], n_best: int, index: cKDTree | None = None
) -> dict[str, Any]:
    """Run the real traversal on held-out samples.

    Records how often the true leaf is among the ``n_best``, and (the figure that matters downstream)
    the error of the best pose grouped by the ``n_best`` exemplars against the sample's pose (Eq. 8,
    roots at the origin), beside the error of the nearest grid pose (the discretisation's own floor).
    """
    found, ranks, evals, visited, pose_err, grid_err = [], [], [], [], [], []
    for s in samples:
        m = match_canvas(s.canvas, library, n_best)
        hit = np.flatnonzero(m.exemplars == s.true_leaf)
        found.append(hit.size > 0)
        ranks.append(int(hit[0]) if hit.size else n_best)
        evals.append(m.evaluations)
        visited.append(m.nodes_visited)
        truth = forward_kinematics(s.pose)
        if len(m.exemplars):
            members = np.concatenate([eset.members_of(int(e)) for e in m.exemplars])
            pose_err.append(float(joint_distance(forward_kinematics(library.poses(members)), truth).min()))
        else:
            pose_err.append(math.inf)
        if index is not None:
            _, nearest = index.query(truth.reshape(1, 24), k=1)
            ids = np.asarray(nearest).ravel()[:1].astype(np.int64)
            grid_err.append(float(joint_distance(forward_kinematics(library.poses(ids)), truth)[0]))
    n = max(len(samples), 1)
    pe = np.array(pose_err)
    out: dict[str, Any] = {
        "n": len(samples),
        "n_best": n_best,
        "true_leaf_recall": float(np.sum(found) / n),
        "median_rank": float(np.median(ranks)) if ranks else None,
        "pose_error_m": float(np.mean(pe[np.isfinite(pe)])) if np.isfinite(pe).any() else None,
        "pose_within_10cm": float(np.mean(pe <= 0.10)) if len(pe) else None,
        "mean_evaluations": float(np.mean(evals)) if evals else None,
        "mean_nodes_visited": float(np.mean(visited)) if visited else None,
    }
    if grid_err:
        out["nearest_grid_error_m"] = float(np.mean(grid_err))
    return out


def scene_sample(
    library: Library, index: cKDTree, canvas: Canvas, camera: Camera, angles: FloatArray, root: FloatArray
) -> Sample:
    """A training or validation sample from a real view of a scene with ground truth.

    Parameters
    ----------
    library : Library
    index : cKDTree
        :func:`pose_index` of the library's grid.
    canvas : Canvas
        The view's canvas as single-view matching builds it (its elevation set and viewer azimuth).
    camera : Camera
        The view's camera.
    angles : (13,) float array, radians
        The person's true world angles (``torso_phi`` the absolute heading).
    root : (3,) float array, metres, world frame
        The person's true root (torso centre).
    """
    pose = np.asarray(angles, dtype=np.float64).reshape(-1).copy()
    X = np.asarray(root, dtype=np.float64).reshape(-1)
    if pose.shape != (13,) or X.shape != (3,) or not (np.all(np.isfinite(pose)) and np.all(np.isfinite(X))):
        raise ValueError(f"need 13 finite angles and a finite 3D root, got shapes {pose.shape} and {X.shape}")
    pose[0] = float(wrap_angle(np.array([pose[0] - canvas.azimuth]))[0])
    eset = library.sets[canvas.elevation_set]
    _, nearest = index.query(forward_kinematics(pose).reshape(1, 24), k=1)
    leaf = int(eset.pose_exemplar[int(np.asarray(nearest).ravel()[0])])
    true_xy = canvas.to_canvas(camera.project(X))[0]
    return Sample(canvas=canvas, true_xy=true_xy, true_leaf=leaf, pose=pose)
