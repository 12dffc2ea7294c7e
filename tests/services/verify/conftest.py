"""Clean renders of the body model as pre-processed frames (edges and masks exactly the model's)."""

from __future__ import annotations

import numpy as np
import pytest

from services.bench.scenes import PART_COLOURS
from services.body.model import N_DOF, POSE_INDEX
from services.geometry.camera import Camera, Rig
from services.preprocess.results import FramePreprocess, PersonDetection, PersonView
from services.preprocess.views import mask_roi
from services.render.model import ModelRenderer
from tests.helpers.scenes import small_rig


def true_pose() -> np.ndarray:
    p = np.zeros(N_DOF)
    p[POSE_INDEX["torso_phi"]] = 0.4
    p[POSE_INDEX["l_shoulder_phi"]] = 0.9
    p[POSE_INDEX["l_elbow_theta"]] = 0.6
    p[POSE_INDEX["r_shoulder_theta"]] = 1.1
    p[POSE_INDEX["r_elbow_theta"]] = 0.9
    return p


ROOT = np.array([0.2, -0.1, 1.15])


def telephoto_rig() -> Rig:
    """Two cameras 90 degrees apart: one as in the benchmark rig, one 60 m away with a long lens.

    The far camera sees the person nearly orthographically: moving a hypothesis along its optical
    axis by a metre hardly changes its image there, while it moves it out of the near camera's view.
    """
    target = np.array([0.0, 0.0, 1.1])
    near = Camera.look_at("near", eye=[3.9, 0.0, 2.5], target=target, width=320, height=240, fx=280.0)
    far = Camera.look_at(
        "far", eye=target + 15.0 * np.array([0.0, 3.9, 1.4]), target=target, width=320, height=240, fx=280.0 * 15.0
    )
    return Rig(cameras=(near, far), fps=20.0)


def render_frame(pose: np.ndarray, root: np.ndarray, pad: float = 0.15, rig: Rig | None = None):
    """A FramePreprocess of one person rendered cleanly, and the colour images (part colours on grey)."""
    rig = small_rig(0.5) if rig is None else rig
    renderer = ModelRenderer()
    views, images = [], {}
    for cam in rig.cameras:
        out = renderer.render(cam, pose, root)
        sil = out.labels > 0
        u0, v0, w, h = box = mask_roi(sil, pad)
        edges = out.edges(internal=True)
        views.append(
            PersonView(
                person=0,
                camera=cam.name,
                bbox=box,
                scale=1.0,
                mask=sil[v0 : v0 + h, u0 : u0 + w],
                edges=edges[v0 : v0 + h, u0 : u0 + w],
                visible=True,
            )
        )
        img = np.full((cam.height, cam.width, 3), 128, np.uint8)
        img[sil] = PART_COLOURS[out.labels[sil]]
        images[cam.name] = img
    person = PersonDetection(0, root, root - 0.4, root + 0.5, float(root[2] + 0.5), 1000)
    return rig, FramePreprocess(index=0, people=(person,), views=tuple(views), foreground={}), images


@pytest.fixture(scope="module")
def clean():
    return render_frame(true_pose(), ROOT)
