"""Texture acquisition, the per-texel Kalman filter and the adaptation rule (services/texture)."""

from __future__ import annotations

import numpy as np
import pytest

from services.body.model import DEFAULT_BODY, body_mesh, posed_vertices
from services.geometry.camera import Camera
from services.render.raster import rasterize_faces
from services.texture import TexelFilter, TrackTexture, acquire, choose_frames, kalman_step, part_thresholds
from services.texture.texels import posed_texels, texel_faces, texel_grid, texture_model
from services.verify.gamma import Gamma

POSE = np.zeros(13)
ROOT = np.array([0.0, 0.0, 1.1])
PALETTE = np.array(
    [[200, 40, 40], [40, 200, 40], [40, 40, 200], [200, 200, 40], [40, 200, 200], [200, 40, 200], [120, 60, 30]],
    dtype=np.float64,
)


def true_color(part: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """A known texture: a colour per part, another on the part's back half (``omega`` < 0)."""
    return PALETTE[(part * 2 + (omega < 0)) % len(PALETTE)]


def ring(n: int, radius: float = 3.0, size: tuple[int, int] = (240, 320)) -> list[Camera]:
    h, w = size
    return [
        Camera.look_at(
            f"c{k}",
            [radius * np.cos(a), radius * np.sin(a), 1.6],
            [0.0, 0.0, 1.1],
            w,
            h,
            w * 1.1,
        )
        for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))
    ]


def render_textured(cam: Camera, background: float = 90.0) -> np.ndarray:
    """The model in POSE rendered into ``cam`` with :func:`true_color` on a fine mesh (face centres'
    surface coordinates), on a grey background."""
    n_eta, n_omega = 40, 64
    mesh = body_mesh(DEFAULT_BODY, n_eta, n_omega)
    V = posed_vertices(mesh, POSE[None], ROOT[None])[0]
    ids, _ = rasterize_faces(cam.project(V), cam.depth(V), mesh.faces, cam.width, cam.height)
    eta = np.linspace(-np.pi / 2, np.pi / 2, n_eta)
    omega = np.linspace(-np.pi, np.pi, n_omega, endpoint=False)
    local = mesh.faces % (n_eta * n_omega)
    om = omega[local % n_omega]
    # the face's mean longitude, across the seam at +-pi as well
    om_c = np.angle(np.exp(1j * om).mean(axis=1))
    del eta
    colors = true_color(mesh.face_part, om_c)
    img = np.full((cam.height, cam.width, 3), background)
    img[ids >= 0] = colors[ids[ids >= 0]]
    return img.astype(np.uint8)


def test_a_known_texture_is_recovered_close_to_the_truth():
    cams = ring(4)
    images = [render_textured(c) for c in cams]
    grid = texel_grid(DEFAULT_BODY, 14, 24)
    ob = acquire(grid, POSE, ROOT, cams, images)
    assert ob.seen.mean() > 0.5
    lum = np.array([img.astype(np.float64).sum(axis=2).mean() for img in images])
    truth = true_color(grid.part, grid.omega)
    # each texel's colour is normalised by the luminance of the image it came from
    expected = truth / lum[np.maximum(ob.camera, 0)][:, None]
    err = np.linalg.norm(ob.colors[ob.seen] - expected[ob.seen], axis=1) / np.linalg.norm(expected[ob.seen], axis=1)
    assert np.median(err) < 0.01
    # the texels that miss lie on silhouette and colour boundaries of the thin parts (hands, forearms)
    assert (err < 0.1).mean() > 0.85


def test_texels_occluded_in_every_camera_stay_unknown():
    # one camera at the person's left: the hanging left arm hides a strip of the torso's flank
    cam = Camera.look_at("side", [0.0, 3.0, 1.1], [0.0, 0.0, 1.1], 160, 120, 170.0)
    img = render_textured(cam)
    grid = texel_grid(DEFAULT_BODY, 14, 24)
    ob = acquire(grid, POSE, ROOT, [cam], [img])
    points, normals = posed_texels(grid, POSE, ROOT)
    # the independent check: a z-buffer of the posed model
    mesh = body_mesh(DEFAULT_BODY, 24, 36)
    V = posed_vertices(mesh, POSE[None], ROOT[None])[0]
    _, zbuf = rasterize_faces(cam.project(V), cam.depth(V), mesh.faces, cam.width, cam.height)
    uv = np.rint(cam.project(points)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    facing = ((cam.center - points) * normals).sum(axis=1) > 0.3 * np.linalg.norm(cam.center - points, axis=1)
    depth = cam.depth(points)
    behind = np.zeros(len(grid), dtype=bool)
    behind[inside] = depth[inside] > zbuf[uv[inside, 1], uv[inside, 0]] + 0.05
    hidden = facing & inside & behind & (grid.part == 0)
    assert hidden.sum() >= 5
    assert not ob.seen[hidden].any()
    # and what faces the camera unhidden is seen
    clear = facing & inside & (depth <= zbuf[np.clip(uv[:, 1], 0, 119), np.clip(uv[:, 0], 0, 159)] + 0.005)
    assert ob.seen[clear].mean() > 0.9


def test_texels_seen_by_no_camera_stay_unknown_in_the_texture_model():
    grid = texel_grid(DEFAULT_BODY, 14, 24)
    known = grid.part == 0
    colors = np.tile([0.3, 0.3, 0.4], (len(grid), 1))
    tm = texture_model(grid, colors, known, (8, 12))
    faces = texel_faces(grid, (8, 12))
    torso = np.unique(faces[known][faces[known] >= 0])
    assert tm.valid[torso].all()
    assert tm.valid.sum() == len(torso)
    np.testing.assert_allclose(tm.colors[torso], [[0.3, 0.3, 0.4]] * len(torso), rtol=1e-6)


def test_the_filter_converges_from_a_wrong_initial_texture():
    rng = np.random.default_rng(0)
    T = 500
    truth = rng.uniform(0.2, 0.5, (T, 3))
    mean, var = np.full((T, 3), 0.9), np.full(T, 0.01)
    for _ in range(60):
        z = truth + rng.normal(0, 0.02, (T, 3))
        mean, var = kalman_step(mean, var, z, np.ones(T, dtype=bool), 1e-5, 4e-4)
    assert np.abs(mean - truth).mean() < 0.01
    assert np.all(var < 1e-4)


def test_first_observation_sets_an_unknown_texel_and_unseen_ones_only_age():
    mean, var = np.zeros((3, 3)), np.array([np.inf, 0.01, np.inf])
    z = np.full((3, 3), 0.4)
    m, v = kalman_step(mean, var, z, np.array([True, False, False]), 1e-3, 4e-4)
    np.testing.assert_allclose(m[0], 0.4)
    assert v[0] == pytest.approx(4e-4)
    np.testing.assert_allclose(m[1], 0.0)
    assert v[1] == pytest.approx(0.011)
    assert np.isinf(v[2])


def test_the_filter_class_agrees_with_the_pure_function():
    rng = np.random.default_rng(1)
    T = 50
    f = TexelFilter(T, 1e-4, 4e-4)
    mean, var = np.zeros((T, 3)), np.full(T, np.inf)
    for _ in range(10):
        z = rng.uniform(0, 1, (T, 3))
        seen = rng.uniform(size=T) < 0.5
        f.step(z, seen)
        mean, var = kalman_step(mean, var, z, seen, 1e-4, 4e-4)
        np.testing.assert_array_equal(f.var, var)
        np.testing.assert_array_equal(f.mean[f.known], mean[np.isfinite(var)])


def test_kalman_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="need mean"):
        kalman_step(np.zeros((3, 3)), np.zeros(2), np.zeros((3, 3)), np.ones(3, bool), 0.0, 1.0)


PARTS = {"torso_head": Gamma(2.0, 2.0), "left_arm": Gamma(1.2, 3.0), "right_arm": Gamma(1.1, 4.0)}


def test_adaptation_does_not_happen_below_the_threshold():
    thr = part_thresholds(PARTS, 4, 0.5)
    frames = np.arange(10, 15)
    below = np.tile(thr - 0.1, (5, 1))
    out = choose_frames(below, np.tile(thr, (5, 1)), frames, np.full(3, -1))
    np.testing.assert_array_equal(out, [-1, -1, -1])
    ll = below.copy()
    ll[2, 1] = thr[1] + 0.5
    ll[4, 1] = thr[1] + 0.2
    out = choose_frames(ll, np.tile(thr, (5, 1)), frames, np.full(3, -1))
    np.testing.assert_array_equal(out, [-1, 12, -1])
    # a frame adapts a part once
    out = choose_frames(ll, np.tile(thr, (5, 1)), frames, np.array([-1, 12, -1]))
    np.testing.assert_array_equal(out, [-1, 14, -1])


def test_thresholds_follow_the_quantile():
    lo, hi = part_thresholds(PARTS, 4, 0.3), part_thresholds(PARTS, 4, 0.8)
    # a stricter quantile (a smaller distance) is a higher log-likelihood
    assert np.all(lo >= hi)
    assert np.all(np.isinf(part_thresholds(PARTS, 0, 0.5)))


def test_track_texture_remembers_the_last_frames():
    t = TrackTexture.empty(4)
    for f in range(7):
        t = t.remember(f, np.full((2, 3), float(f)), np.zeros(3), 5)
    np.testing.assert_array_equal(t.frames, [2, 3, 4, 5, 6])
    assert len(t.part_ll) == 5 and t.part_ll[0][0, 0] == 2.0
    assert t.thresholds.shape == (5, 3)


def test_the_adaptation_quantile_travels_with_the_likelihoods_into_the_job_configuration():
    from services.io.likelihoods import read_likelihoods
    from services.pipeline.config import job_config
    from services.verify.likelihood import Likelihoods

    base = read_likelihoods()
    lik = Likelihoods(base.shape, base.parts, base.texture, base.expand_margin, base.provenance, 0.3)
    back = Likelihoods.from_dict(lik.to_dict())
    assert back.adapt_quantile == 0.3 and Likelihoods.from_dict(base.to_dict()).adapt_quantile is None
    assert job_config("st-det-pred", likelihoods=lik).texture.adapt_quantile == 0.3
    assert (
        job_config("st-det-pred", {"texture": {"adapt_quantile": 0.7}}, likelihoods=lik).texture.adapt_quantile == 0.7
    )
    with pytest.raises(ValueError, match="adapt_quantile must lie in"):
        Likelihoods(base.shape, base.parts, adapt_quantile=1.5)


def test_the_debug_pictures_show_unknown_texels_white():
    from services.texture.figures import model_views, texture_maps

    grid = texel_grid(DEFAULT_BODY, 4, 6)
    t = TrackTexture.empty(len(grid))
    known = grid.part == 0
    t = TrackTexture(
        np.where(known[:, None], np.full((len(grid), 3), 1 / 3), 0.0),
        np.where(known, 1e-3, np.inf),
        t.last_adapted,
        t.frames,
        (),
        t.thresholds,
    )
    maps = texture_maps(grid, [TrackTexture.empty(len(grid)), t], texel_px=2)
    assert maps.shape == (2 * (4 * 2 + 4), 9 * (6 * 2 + 4), 3)
    assert (maps[2:10, 2:14] == 255).all(), "the first texture knows nothing"
    assert (maps[14:22, 2:14] == 128).all(), "the known torso texels at mid-grey"
    assert (maps[14:22, 18:30] == 255).all(), "the unknown neck texels white"
    views = model_views(grid, t, POSE, ROOT, views=2, size=(60, 40))
    assert views.shape == (60, 80, 3) and (views == 255).any() and (views == 128).any()
