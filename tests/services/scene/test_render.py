import numpy as np
import pytest
import trimesh

from services.geometry.rigs import default_rig
from services.scene.actor import BONES, Actor, ActorMesh, ActorPose, ActorShape, random_outfit
from services.scene.background import Library, build_environment
from services.scene.render import SceneRenderer, SensorModel, apply_sensor, virtual_views


def _marker(points, radius=0.07):
    """An 'actor' that is a sphere, placed at each of ``points`` in turn (one frame each)."""
    sph = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    v = np.asarray(sph.vertices, dtype=np.float64)
    n_b = len(BONES)
    mesh = ActorMesh(
        vertices=v,
        normals=v / radius,
        uv=np.full((len(v), 2), 0.5),
        faces=np.asarray(sph.faces, dtype=np.int32),
        bones=np.zeros((len(v), 3), dtype=np.int32),
        weights=np.tile([1.0, 0.0, 0.0], (len(v), 1)),
        bind_inverse=np.tile(np.eye(4), (n_b, 1, 1)),
        texture=np.full((8, 8, 3), 255, dtype=np.uint8),
        shoe=np.zeros(len(v), dtype=bool),
    )
    F = len(points)
    T = np.tile(np.eye(4), (F, n_b, 1, 1))
    T[:, :, :3, 3] = np.asarray(points)[:, None, :]
    pose = ActorPose(T, np.zeros((F, 6, 4, 4)), np.zeros((F, 13)), np.asarray(points), np.zeros((F, 8, 3)))
    actor = Actor(ActorShape(), random_outfit(np.random.default_rng(0)), mesh, 0)
    return actor, pose


@pytest.fixture(scope="module")
def rig():
    return default_rig()


POINTS = np.array([[0.0, 0.0, 1.2], [0.8, -0.6, 1.6], [-1.2, 1.0, 0.4], [1.4, 1.3, 1.0], [-0.9, -1.5, 1.9]])


def test_rendered_marker_lands_where_the_camera_projects_it(rig):
    """Lens distortion: the rendered image and the masks match Camera.project."""
    env = build_environment(np.random.default_rng(1), Library(), 1.0, train=False)
    renderer = SceneRenderer(rig, env, [_marker(POINTS)])
    try:
        for f, p in enumerate(POINTS):
            with_marker = renderer.render(f, 0.0)
            without = renderer.render(f, 0.0, with_people=False)
            for cam, (img, lab), (bg, _) in zip(rig.cameras, with_marker, without, strict=True):
                uv = cam.project(p)[0]
                if not cam.in_image(uv[None], margin=-12)[0]:
                    continue
                rows, cols = np.nonzero(lab)
                assert len(rows) > 20
                np.testing.assert_allclose([cols.mean(), rows.mean()], uv, atol=0.25)
                # the composited image shows the marker where the mask says, nothing elsewhere nearby
                diff = np.abs(img.astype(int) - bg.astype(int)).max(axis=2)
                window = np.zeros(diff.shape, dtype=bool)
                r0, c0 = int(uv[1]) - 20, int(uv[0]) - 20
                window[r0 : r0 + 41, c0 : c0 + 41] = True
                inside = lab > 0
                assert diff[inside].mean() > 10 * max(diff[window & ~inside].mean(), 0.5)
            for k, cam in enumerate(rig.cameras):
                uv = cam.project(p)[0]
                if not cam.in_image(uv[None], margin=-12)[0]:
                    continue
                alpha = renderer.foreground(f, k)[..., 3].astype(float)
                rows, cols = np.mgrid[0 : cam.height, 0 : cam.width]
                centroid = [np.sum(cols * alpha) / alpha.sum(), np.sum(rows * alpha) / alpha.sum()]
                np.testing.assert_allclose(centroid, uv, atol=0.2)
    finally:
        renderer.close()


def test_virtual_views_cover_every_distorted_pixel(rig):
    views = virtual_views(rig)
    assert len({(v.width, v.height) for v in views}) == 1
    for v, cam in zip(views, rig.cameras, strict=True):
        assert v.map_x.shape == (cam.height, cam.width)
        assert v.map_x.min() >= 0 and v.map_x.max() <= v.width - 1
        assert v.map_y.min() >= 0 and v.map_y.max() <= v.height - 1
        # barrel distortion: the pinhole needs a wider field of view than the camera's image
        assert v.width > cam.width and v.height > cam.height


def test_sensor_model_is_deterministic_and_adds_noise():
    img = np.full((48, 64, 3), 120, dtype=np.uint8)
    img[..., 0] = 200
    sensor = SensorModel.random(np.random.default_rng(3))
    a = apply_sensor(img, sensor, 0.5, np.random.default_rng(9))
    b = apply_sensor(img, sensor, 0.5, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    assert a.shape == img.shape and a.dtype == np.uint8
    assert a[..., 2].mean() > a[..., 0].mean()  # RGB in, BGR out
    assert a[20:28, 28:36].std() > 0.5
    c = apply_sensor(img, sensor, 0.5, np.random.default_rng(10))
    assert not np.array_equal(a, c)
