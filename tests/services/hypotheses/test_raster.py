import numpy as np
import pytest

from services.body.model import DEFAULT_LIMITS, anatomically_plausible, self_collisions
from services.hypotheses.raster import (
    ExemplarView,
    SilhouetteRenderer,
    contour_points,
    fill_reference,
    fill_triangles,
)
from services.render.model import ModelRenderer, silhouette_edges


@pytest.fixture(scope="module")
def poses():
    rng = np.random.default_rng(3)
    c = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(400, 13))
    return c[anatomically_plausible(c) & ~self_collisions(c)][:40]


@pytest.mark.parametrize("elevation_deg", [0.0, 20.0, 45.0])
def test_batch_silhouettes_equal_model_renderer_with_the_same_mesh(poses, elevation_deg):
    view = ExemplarView.for_scale(np.deg2rad(elevation_deg), 40.0)
    fast = SilhouetteRenderer(n_eta=10, n_omega=14).silhouettes(view, poses)
    ref = ModelRenderer(n_eta=10, n_omega=14).silhouettes_orthographic(view.camera, poses)
    assert fast.shape == ref.shape == (len(poses), view.height, view.width)
    assert np.array_equal(fast, ref)


def test_culling_and_compiled_fill_agree_with_the_plain_reference(poses):
    view = ExemplarView.for_scale(np.deg2rad(20.0), 30.0)
    r = SilhouetteRenderer()
    uv = r.project(view, poses[:5])
    for k in range(5):
        full = fill_reference(uv[k], r.mesh.faces, view.width, view.height)
        assert np.array_equal(fill_triangles(uv[k], r.mesh.faces, view.width, view.height), full)
        assert np.array_equal(fill_triangles(uv[k], r.mesh.faces, view.width, view.height, cull=True), full)
        assert full.sum() > 100
    with pytest.raises(ValueError, match="faces must index the"):
        fill_triangles(uv[0][:10], r.mesh.faces, view.width, view.height)
    with pytest.raises(ValueError, match=r"faces must be an \(F, 3\) integer array"):
        fill_triangles(uv[0], r.mesh.faces.astype(float), view.width, view.height)


def test_coarse_exemplar_mesh_stays_close_to_the_default_renderer(poses):
    view = ExemplarView.for_scale(np.deg2rad(20.0), 40.0)
    coarse = SilhouetteRenderer().silhouettes(view, poses)
    ref = ModelRenderer().silhouettes_orthographic(view.camera, poses)
    iou = (coarse & ref).sum(axis=(1, 2)) / (coarse | ref).sum(axis=(1, 2))
    assert iou.min() > 0.92 and iou.mean() > 0.97


def test_frame_holds_every_pose_and_contours_match_silhouette_edges(poses):
    view = ExemplarView.for_scale(np.deg2rad(30.0), 40.0)
    masks = SilhouetteRenderer().silhouettes(view, poses)
    assert not masks[:, 0].any() and not masks[:, -1].any() and not masks[:, :, 0].any() and not masks[:, :, -1].any()
    ptr, pts = contour_points(masks, view.cx, view.cy)
    for k in (0, 7, 19):
        e = silhouette_edges(masks[k])
        rows, cols = np.nonzero(e)
        got = pts[ptr[k] : ptr[k + 1]]
        assert np.array_equal(got[:, 0], cols - view.cx) and np.array_equal(got[:, 1], rows - view.cy)
