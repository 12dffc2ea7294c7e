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
        capture_bones=np.zeros((len(v), 4), dtype=np.int32),
        capture_weights=np.tile([1.0, 0.0, 0.0, 0.0], (len(v), 1)),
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


def _lit_environment(sun_direction):
    """A scene with a known sun (intensity 3), ambient 0.3 and the lamp off."""
    from services.scene.background import Lighting

    env = build_environment(np.random.default_rng(2), Library(), 1.0, train=False)
    env.lighting = Lighting(
        sun_direction=np.asarray(sun_direction, dtype=float),
        sun=lambda t: 3.0,
        ambient=lambda t: 0.3,
        lamp_position=lambda t: np.array([0.0, 3.0, 2.8]),
        lamp=lambda t: 0.0,
        lamp_colour=(1.0, 1.0, 1.0),
    )
    return env


def _grey(img, uv):
    c, r = np.round(uv).astype(int)
    return float(img[r - 1 : r + 2, c - 1 : c + 2].astype(float).mean())


@pytest.mark.parametrize("shadows", ["cast", "contact"])
def test_the_sun_casts_the_shadow_where_the_light_geometry_says(rig, shadows):
    # the sun 45 degrees up in the +x direction: a ball 1 m up throws its shadow 1 m towards -x
    d = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2.0)
    ball = np.array([0.2, -0.1, 1.0])
    shadow = ball - ball[2] / d[2] * d
    below = ball * [1.0, 1.0, 0.0]
    np.testing.assert_allclose(shadow, [-0.8, -0.1, 0.0])
    renderer = SceneRenderer(rig, _lit_environment(d), [_marker([ball], radius=0.15)], shadows=shadows)
    try:
        lit = renderer.render(0, 0.0)
        empty = renderer.render(0, 0.0, with_people=False)
    finally:
        renderer.close()
    seen = 0
    for cam, (img, _), (bg, _) in zip(rig.cameras, lit, empty, strict=True):
        at_shadow = _grey(img, cam.project(shadow)[0]) / _grey(bg, cam.project(shadow)[0])
        at_below = _grey(img, cam.project(below)[0]) / _grey(bg, cam.project(below)[0])
        far = cam.project(shadow + np.array([0.0, 0.6, 0.0]))[0]
        if shadows == "cast":
            # direct sun gone, ambient left: (0.3 / (0.3 + 3 * 0.96 / pi * cos 45)) ** (1 / 2.2) = 0.59
            assert at_shadow == pytest.approx(0.59, abs=0.04), cam.name
            assert at_below == pytest.approx(1.0, abs=0.02), cam.name
        else:
            # the sun's light dimmed by 0.55 under the ball: (0.3 + 0.45 * 0.648) / 0.948 = 0.62, 0.81 in sRGB
            assert at_shadow == pytest.approx(1.0, abs=0.02), cam.name
            assert at_below == pytest.approx(0.81, abs=0.03), cam.name
        assert _grey(img, far) == pytest.approx(_grey(bg, far), abs=1.0), cam.name
        seen += 1
    assert seen == 3


def test_a_walker_in_front_hides_the_person_in_that_view_only(rig):
    person = np.array([0.0, 0.0, 1.0])
    cam1 = rig.cameras[1]
    walker = cam1.center + 0.6 * (person - cam1.center)
    views = []
    for extras in ([], [_marker([walker], radius=0.2)]):
        env = build_environment(np.random.default_rng(1), Library(), 1.0, train=False)
        renderer = SceneRenderer(rig, env, [_marker([person], radius=0.15)], extras)
        try:
            views.append([lab for _, lab in renderer.render(0, 0.0)])
        finally:
            renderer.close()
    masks, hidden = views
    assert all(m.sum() > 300 for m in masks)
    assert hidden[1].sum() < 0.05 * masks[1].sum()
    np.testing.assert_array_equal(hidden[0], masks[0])
    np.testing.assert_array_equal(hidden[2], masks[2])
    # the walker itself is never in a mask
    assert set(np.unique(hidden[1])) <= {0, 1}


def test_a_stale_cache_entry_under_a_reused_frame_id_is_not_taken(rig):
    """The linearised backdrop frames are cached per time step by the frame's id; Python reuses the id
    of a freed frame (procedural backdrops make a new frame per call), so an entry under that id
    holding another frame must be recomputed, not used."""
    from services.scene.render import EnvironmentView

    for seed in range(50):
        env = build_environment(np.random.default_rng(seed), Library(), 2.0, train=False)
        view = EnvironmentView(rig.cameras[0], env)
        animated = [p for p, _, _ in view.panels if p.source.animated]
        if animated:
            break
    assert animated, "no environment with an animated panel among 50 seeds"
    t = 0.5
    for p in animated:
        fixed = p.source.frame(t)
        p.source.frame = lambda _t, fixed=fixed: fixed  # the same object on every call
    clean = view.image(t, env.lighting, [], {})
    poisoned: dict = {}
    for p in animated:
        frame = p.source.frame(t)
        # another frame that once had this id, and its linearised pixels
        poisoned[id(frame)] = (np.full_like(frame, 255), np.ones(frame.shape, np.float32))
    np.testing.assert_array_equal(view.image(t, env.lighting, [], poisoned), clean)
