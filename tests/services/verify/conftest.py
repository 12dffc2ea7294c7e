"""Clean renders of the body model as pre-processed frames (edges and masks exactly the model's)."""

from __future__ import annotations

import numpy as np
import pytest

from services.bench.scenes import PART_COLOURS
from services.body.model import N_DOF, POSE_INDEX
from services.preprocess.results import FramePreprocess, PersonDetection, PersonView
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
        rows, cols = np.nonzero(sil)
        h, w = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
        u0, v0 = max(cols.min() - int(pad * w), 0), max(rows.min() - int(pad * h), 0)
        u1, v1 = min(cols.max() + int(pad * w) + 1, cam.width), min(rows.max() + int(pad * h) + 1, cam.height)
        edges = out.edges(internal=True)
        views.append(
            PersonView(
                person=0,
                camera=cam.name,
                bbox=(int(u0), int(v0), int(u1 - u0), int(v1 - v0)),
                scale=1.0,
                mask=sil[v0:v1, u0:u1],
                edges=edges[v0:v1, u0:u1],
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
