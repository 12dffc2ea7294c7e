"""The default rig is the one its docstring describes (the benchmark scenes and tests rely on it)."""

import numpy as np
import pytest

from services.geometry.rigs import default_rig

TARGET = np.array([0.0, 0.0, 1.1])


def test_three_vga_cameras_at_20_hz():
    rig = default_rig()
    assert rig.names == ["cam0", "cam1", "cam2"]
    assert [c.size for c in rig.cameras] == [(640, 480)] * 3
    assert rig.fps == 20.0 and default_rig(fps=25.0).fps == 25.0


def test_cameras_stand_2_5_m_high_3_9_m_from_the_centre_105_degrees_apart():
    centres = np.array([c.center for c in default_rig().cameras])
    np.testing.assert_allclose(centres[:, 2], 2.5, atol=1e-9)
    np.testing.assert_allclose(np.hypot(centres[:, 0], centres[:, 1]), 3.9, atol=1e-9)
    azimuths = np.degrees(np.arctan2(centres[:, 1], centres[:, 0]))
    np.testing.assert_allclose(azimuths, [-105.0, 0.0, 105.0], atol=1e-9)


def test_cameras_look_at_a_point_1_1_m_above_the_centre_with_up_upwards():
    for cam in default_rig().cameras:
        towards = (TARGET - cam.center) / np.linalg.norm(TARGET - cam.center)
        np.testing.assert_allclose(cam.optical_axis, towards, atol=1e-12)
        # no roll: the camera x axis is horizontal, and a point above the target images higher up
        assert cam.R[0, 2] == pytest.approx(0.0, abs=1e-12)
        below, above = cam.project(np.array([TARGET, TARGET + np.array([0.0, 0.0, 0.5])]))
        assert above[1] < below[1] - 50


def test_about_60_degrees_of_view_mild_barrel_distortion_and_intrinsics_that_differ():
    cams = default_rig().cameras
    hfov = [np.degrees(2 * np.arctan(c.width / 2 / c.K[0, 0])) for c in cams]
    assert all(58.0 < f < 61.0 for f in hfov), hfov
    assert all(-0.2 < c.dist[0] < 0.0 for c in cams)  # k1 < 0: barrel, and mild
    assert len({c.K[0, 0] for c in cams}) == 3 and len({c.K[0, 2] for c in cams}) == 3
    assert all(0.0 < c.K[1, 1] / c.K[0, 0] - 1.0 < 0.01 for c in cams)


def test_every_camera_sees_a_standing_person_within_1_m_of_the_centre_head_to_feet():
    rig = default_rig()
    angles = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    xy = np.concatenate([[[0.0, 0.0]], np.c_[np.cos(angles), np.sin(angles)]])
    # feet and top of the head (1.8 m tall)
    points = np.concatenate([np.c_[xy, np.zeros(len(xy))], np.c_[xy, np.full(len(xy), 1.8)]])
    for cam in rig.cameras:
        assert cam.depth(points).min() > 2.0
        assert cam.in_image(cam.project(points)).all(), cam.name
