"""Clean renders of the body model as pre-processed frames (edges and masks exactly the model's)."""

from __future__ import annotations

import numpy as np
import pytest

from services.bench.scenes import PART_COLOURS
from services.body.model import N_DOF, POSE_INDEX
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


def render_frame(pose: np.ndarray, root: np.ndarray, pad: float = 0.15):
    """A FramePreprocess of one person rendered cleanly, and the colour images (part colours on grey)."""
    rig = small_rig(0.5)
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
