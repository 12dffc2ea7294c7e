"""Small synthetic sequences with known answers, for pipeline and job tests.

People are the body model rendered with part colours over a fixed textured background with
sensor noise; ground truth comes from the same poses. (The benchmark proper renders a distinct,
detailed actor: see ``posetrellis synth``.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.bench.scenes import PART_COLOURS
from services.body.model import N_DOF, POSE_INDEX, POSE_NAMES, forward_kinematics
from services.geometry.camera import Rig
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.files import write_json
from services.io.sequence import GroundTruth, write_groundtruth, write_image
from services.render.model import ModelRenderer


def small_rig(scale: float = 0.5) -> Rig:
    rig = default_rig()
    return Rig(cameras=tuple(c.rescaled(scale) for c in rig.cameras), fps=rig.fps)


def write_scene(
    root: Path,
    n_frames: int = 12,
    people: int = 1,
    seed: int = 0,
    scale: float = 0.5,
    corrupt_frame: int | None = None,
    walks: list[tuple[tuple[float, float], tuple[float, float]]] | None = None,
    pace: float = 1.0,
    angles: bool = False,
    empty_frames: int = 0,
) -> Path:
    """Write a sequence of ``people`` walking model figures; returns ``root``.

    ``walks`` gives each person's start ``(x, y)`` and step per frame ``(dx, dy)``, metres (default:
    apart, walking the same way). ``pace`` scales how fast the angles change (1: the torso turns 0.3 rad a
    frame); with ``angles`` the true poses go into ``groundtruth_angles.json`` too; ``empty_frames`` empty-scene
    frames go into ``background/``."""
    rng = np.random.default_rng(seed)
    rig = small_rig(scale)
    write_calibration(rig, root / "calibration.json")
    renderer = ModelRenderer()
    backgrounds = {}
    for cam in rig.cameras:
        base = rng.integers(40, 200, size=(cam.height // 8 + 1, cam.width // 8 + 1, 3)).astype(np.uint8)
        backgrounds[cam.name] = np.kron(base, np.ones((8, 8, 1), np.uint8))[: cam.height, : cam.width]
    starts = [np.array([-0.9 + 1.6 * k, -0.6 + 0.9 * k, 1.15]) for k in range(people)]
    steps = [np.array([0.04, 0.02, 0.0])] * people
    if walks is not None:
        starts = [np.array([x, y, 1.15]) for (x, y), _ in walks]
        steps = [np.array([dx, dy, 0.0]) for _, (dx, dy) in walks]
    for k in range(empty_frames):
        for cam in rig.cameras:
            noisy = np.clip(backgrounds[cam.name] + rng.normal(0, 3, backgrounds[cam.name].shape), 0, 255)
            write_image(root / "background" / cam.name / f"{k:06d}.png", noisy.astype(np.uint8))
    gt: dict[int, dict[int, np.ndarray]] = {}
    true_poses: dict[int, list[dict[str, object]]] = {}
    for i in range(n_frames):
        gt[i] = {}
        poses, roots = [], []
        for k in range(people):
            p = np.zeros(N_DOF)
            p[POSE_INDEX["torso_phi"]] = 0.3 * pace * i + k
            p[POSE_INDEX["l_shoulder_phi"]] = 0.5 + 0.4 * np.sin(0.5 * pace * i + k)
            p[POSE_INDEX["r_shoulder_theta"]] = 0.6 + 0.5 * np.cos(0.4 * pace * i)
            p[POSE_INDEX["r_elbow_theta"]] = 0.8
            person_root = starts[k] + steps[k] * i
            poses.append(p)
            roots.append(person_root)
            gt[i][k] = forward_kinematics(p, person_root)[0]
            true_poses.setdefault(i, []).append(
                {"id": k, "angles": [float(x) for x in p], "root": [float(x) for x in person_root]}
            )
        for cam in rig.cameras:
            img = backgrounds[cam.name].astype(np.int16)
            mask = np.zeros((cam.height, cam.width), bool)
            depth = np.full((cam.height, cam.width), np.inf, np.float32)
            for p, person_root in zip(poses, roots, strict=True):
                out = renderer.render(cam, p, person_root)
                nearer = (out.labels > 0) & (out.depth < depth)
                img[nearer] = PART_COLOURS[out.labels[nearer]]
                depth[nearer] = out.depth[nearer]
                mask |= out.labels > 0
            img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
            path = root / "frames" / cam.name / f"{i:06d}.png"
            if corrupt_frame is not None and i == corrupt_frame and cam.name == rig.cameras[0].name:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(b"this is not a png")
            else:
                write_image(path, img)
            write_image(root / "masks" / cam.name / f"{i:06d}.png", mask.astype(np.uint8) * 255)
    write_groundtruth(GroundTruth(gt), root / "groundtruth.json")
    if angles:
        write_json(
            root / "groundtruth_angles.json",
            {
                "pose_names": list(POSE_NAMES),
                "people": [{"id": k} for k in range(people)],
                "frames": [{"index": i, "people": true_poses[i]} for i in range(n_frames)],
            },
        )
    return root
