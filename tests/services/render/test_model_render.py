import cv2
import numpy as np
import pytest

from services.body.model import DEFAULT_BODY, PART_NAMES, POSE_INDEX, part_transforms
from services.body.superquadric import surface_points
from services.geometry.camera import Camera, OrthographicCamera
from services.geometry.rigs import default_rig
from services.render.model import ModelRenderer, occlusion_edges, silhouette_edges
from services.render.raster import rasterize, rasterize_faces, rasterize_reference


@pytest.fixture(scope="module")
def renderer():
    return ModelRenderer()


def pose(**deg):
    p = np.zeros(13)
    for k, v in deg.items():
        p[POSE_INDEX[k]] = np.deg2rad(v)
    return p


POSES = [
    pose(),
    pose(l_shoulder_phi=90, r_shoulder_theta=60, r_elbow_theta=90, torso_phi=40),
    pose(torso_phi=-150, torso_theta=20, l_shoulder_phi=160, r_shoulder_phi=30, r_elbow_theta=120, head_phi=40),
]
ROOT = np.array([0.2, -0.1, 1.15])


def dense_surface(p, root, project):
    T = part_transforms(p, root)[0]
    pts = []
    for k, part in enumerate(DEFAULT_BODY.parts):
        local = surface_points(part.shape, 80, 120)
        pts.append(local @ T[k, :3, :3].T + T[k, :3, 3])
    return project(np.concatenate(pts))


@pytest.mark.parametrize("k", range(len(POSES)))
def test_silhouette_holds_the_projected_surface_and_nothing_far_outside(renderer, k):
    cam = default_rig().cameras[k % 3]
    sil = renderer.render(cam, POSES[k], ROOT).silhouette
    uv = dense_surface(POSES[k], ROOT, cam.project)
    px = np.round(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
    px = px[inside]
    grown = cv2.dilate(sil.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert grown[px[:, 1], px[:, 0]].mean() > 0.999
    hit = np.zeros_like(sil)
    hit[px[:, 1], px[:, 0]] = True
    dist = cv2.distanceTransform((~hit).astype(np.uint8), cv2.DIST_L2, 5)
    assert dist[sil].max() <= 2.0
    assert sil.sum() > 2000


def test_silhouette_agrees_with_opencv_convex_hull_union(renderer):
    # independent reference: each superquadric is convex, so its image is the convex hull of its projected surface
    cam = default_rig().cameras[1]
    for p in POSES:
        sil = renderer.render(cam, p, ROOT).silhouette
        T = part_transforms(p, ROOT)[0]
        ref = np.zeros((cam.height, cam.width), np.uint8)
        core = np.zeros((cam.height, cam.width), bool)
        for k, part in enumerate(DEFAULT_BODY.parts):
            uv = cam.project(surface_points(part.shape, 30, 40) @ T[k, :3, :3].T + T[k, :3, 3])
            one = np.zeros_like(ref)
            cv2.fillConvexPoly(one, cv2.convexHull(np.round(uv * 16).astype(np.int32)), 1, lineType=cv2.LINE_8, shift=4)
            ref |= one
            # the mesh's chords cut inside the curved surface by up to about 1.5 px on the torso
            core |= cv2.erode(one, np.ones((5, 5), np.uint8)) > 0
        assert sil[core].all()
        assert (cv2.dilate(ref, np.ones((3, 3), np.uint8)) > 0)[sil].mean() > 0.999
        ref_b = ref > 0
        assert (sil & ref_b).sum() / (sil | ref_b).sum() > 0.9


def test_face_ids_agree_with_labels_and_depth(renderer):
    cam = Camera.look_at("c", [3, 0, 1.2], [0, 0, 1.0], 96, 72, 90.0)
    V = renderer.vertices(POSES[1], [0, 0, 1.0])
    uv, z = cam.project(V), cam.depth(V)
    lab = (renderer.mesh.face_part + 1).astype(np.uint8)
    labels, depth = rasterize(uv, z, renderer.mesh.faces, lab, 96, 72)
    ids, depth_ids = rasterize_faces(uv, z, renderer.mesh.faces, 96, 72)
    assert ids.dtype == np.int32 and (ids >= 0).sum() > 100
    np.testing.assert_array_equal(ids >= 0, labels > 0)
    np.testing.assert_array_equal(np.where(ids >= 0, lab[ids], 0), labels)
    np.testing.assert_array_equal(depth_ids, depth)


def test_numba_rasterizer_matches_the_plain_reference(renderer, rng):
    cam = Camera.look_at("c", [3, 0, 1.2], [0, 0, 1.0], 96, 72, 90.0)
    V = renderer.vertices(POSES[1], [0, 0, 1.0])
    uv, z = cam.project(V), cam.depth(V)
    lab = (renderer.mesh.face_part + 1).astype(np.uint8)
    a, da = rasterize(uv, z, renderer.mesh.faces, lab, 96, 72)
    b, db = rasterize_reference(uv, z, renderer.mesh.faces, lab, 96, 72)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(da, db, rtol=1e-6)
    # orthographic mode on random triangles
    uv = rng.uniform(-5, 40, size=(30, 2))
    z = rng.uniform(1, 2, size=30)
    f = rng.integers(0, 30, size=(20, 3)).astype(np.int32)
    lab = rng.integers(1, 9, size=20).astype(np.uint8)
    a, _ = rasterize(uv, z, f, lab, 32, 24, perspective=False)
    b, _ = rasterize_reference(uv, z, f, lab, 32, 24, perspective=False)
    np.testing.assert_array_equal(a, b)


def test_depth_buffer_is_the_true_depth(renderer):
    # a single triangle facing the camera at 2 m: every covered pixel has depth 2
    cam = Camera.look_at("c", [0, -2, 0], [0, 0, 0], 64, 48, 50.0)
    tri = np.array([[-1.0, 0, -1], [1.0, 0, -1], [0.0, 0, 1]])
    lab, depth = rasterize(
        cam.project(tri), cam.depth(tri), np.array([[0, 1, 2]], np.int32), np.array([3], np.uint8), 64, 48
    )
    assert (lab == 3).sum() > 100
    np.testing.assert_allclose(depth[lab == 3], 2.0, rtol=1e-6)
    assert np.isinf(depth[lab == 0]).all()


def test_labels_respect_occlusion(renderer):
    cam = default_rig().cameras[1]  # at +x, looking at the person who faces +x
    p = pose(l_shoulder_theta=90)  # left arm pointing at the camera
    out = renderer.render(cam, p, [0, 0, 1.2])
    hand_centre = part_transforms(p, [0, 0, 1.2])[0, PART_NAMES.index("l_hand"), :3, 3]
    u, v = np.round(cam.project(hand_centre)[0]).astype(int)
    assert out.labels[v, u] == PART_NAMES.index("l_hand") + 1
    assert out.part_mask("torso").sum() > 0
    # the arm in front of the torso is outlined by occlusion edges, the plain contour does not show it
    inner = out.edges(internal=True) & ~out.edges(internal=False)
    assert inner.sum() > 20
    groups = [out.group_mask(g) for g in ("torso_head", "left_arm", "right_arm")]
    np.testing.assert_array_equal(np.logical_or.reduce(groups), out.silhouette)
    with pytest.raises(ValueError, match="unknown part group"):
        out.group_mask("legs")


def test_region_of_interest_is_a_crop_of_the_full_rendering(renderer):
    cam = default_rig().cameras[0]
    full = renderer.render(cam, POSES[1], ROOT)
    roi = renderer.render(cam, POSES[1], ROOT, roi=(250, 120, 180, 260))
    np.testing.assert_array_equal(roi.labels, full.labels[120:380, 250:430])
    assert roi.offset == (250, 120)


def test_orthographic_rendering_holds_the_projected_surface(renderer):
    view = OrthographicCamera.from_angles(0.4, np.deg2rad(25), 50.0, 120, 160, 59.5, 79.5)
    for p in POSES:
        sil = renderer.render_orthographic(view, p).silhouette
        px = np.round(dense_surface(p, np.zeros(3), view.project)).astype(int)
        grown = cv2.dilate(sil.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert grown[px[:, 1], px[:, 0]].mean() > 0.999
        batch = renderer.silhouettes_orthographic(view, np.stack([p, p]))
        np.testing.assert_array_equal(batch[1], sil)


def test_silhouette_edges_of_a_square():
    m = np.zeros((10, 10), bool)
    m[2:7, 3:8] = True
    e = silhouette_edges(m)
    assert e.sum() == 16
    assert not e[4, 5] and e[2, 5] and e[6, 7]
    full = silhouette_edges(np.ones((4, 4), bool))
    assert full.sum() == 12  # the image border counts as background


def test_occlusion_edges_need_a_depth_step():
    labels = np.zeros((5, 6), np.uint8)
    labels[:, :3], labels[:, 3:] = 1, 2
    depth = np.ones((5, 6), np.float32)
    assert not occlusion_edges(labels, depth).any()
    depth[:, 3:] = 1.5
    e = occlusion_edges(labels, depth)
    assert e[:, 2].all() and e.sum() == 5
