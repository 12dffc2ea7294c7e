"""Rendered scenes: the ideal pre-processing's regions of interest are the silhouettes' grown boxes."""

import numpy as np

from services.bench.scenes import render_views
from services.body.model import N_DOF
from services.preprocess import PreprocessConfig
from services.preprocess.views import mask_roi
from tests.helpers.scenes import small_rig


def test_each_view_holds_the_silhouette_in_its_box_grown_by_the_margin():
    rig = small_rig(0.5)
    cfg = PreprocessConfig()
    root = np.array([0.2, -0.1, 1.15])
    frame = render_views(rig, np.zeros((1, N_DOF)), root[None], np.random.default_rng(0), config=cfg)
    assert len(frame.preprocess.views) == len(rig)
    for view in frame.preprocess.views:
        image = frame.images[view.camera]
        u0, v0, w, h = view.bbox
        full = np.zeros(image.shape[:2], bool)
        full[v0 : v0 + h, u0 : u0 + w] = view.mask
        assert view.visible and view.mask.any()
        assert view.bbox == mask_roi(full, cfg.roi_margin)
        np.testing.assert_array_equal(frame.preprocess.foreground[view.camera], full)
    np.testing.assert_array_equal(frame.preprocess.people[0].position, root)
