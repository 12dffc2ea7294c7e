import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.motion.bvh import forward_kinematics, parse_bvh, read_bvh
from services.motion.clips import load_clip
from services.motion.skeleton import UNITS, axis_change, detect_unit, euler_matrices
from tests.services.motion.samples import LEFT_ARM_UP, REST, simple_bvh


@pytest.mark.parametrize("axes", ["zxy", "zyx", "xyz", "yzx"])
def test_euler_matrices_agree_with_scipy_intrinsic(axes, rng):
    a = rng.uniform(-np.pi, np.pi, size=(20, 3))
    ours = euler_matrices(a, axes)
    ref = Rotation.from_euler(axes.upper(), a).as_matrix()
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_axis_change_is_a_rotation_taking_up_to_z():
    for up in ("+x", "-x", "+y", "-y", "+z", "-z"):
        A = axis_change(up)
        np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(A) == pytest.approx(1.0)
        v = np.zeros(3)
        v["xyz".index(up[1])] = 1.0 if up[0] == "+" else -1.0
        np.testing.assert_allclose(A @ v, [0, 0, 1], atol=1e-12)


def test_unit_detection_from_a_persons_span():
    assert detect_unit(175.0) == "cm"
    assert detect_unit(1.75) == "m"
    assert detect_unit(1750.0) == "mm"
    assert detect_unit(30.0) == "cmu"
    assert detect_unit(68.0) == "inch"
    assert UNITS["cmu"] == pytest.approx(0.0254 / 0.45)
    with pytest.raises(ValueError, match="length unit"):
        detect_unit(0.0)


def test_parse_and_forward_kinematics_of_a_small_file(tmp_path):
    text = simple_bvh([REST, LEFT_ARM_UP])
    bvh = parse_bvh(text)
    assert bvh.motion.shape == (2, 6 + 19 * 3)
    assert "Head_end" in bvh.joint_names and bvh.frame_time == pytest.approx(1 / 30, rel=1e-4)
    pos, _ = forward_kinematics(bvh)
    i = bvh.joint_names.index
    # rest pose: hand below the shoulder; raised: above, by the arm's length (29 + 26 cm)
    assert pos[0, i("LeftHand"), 1] == pytest.approx(pos[0, i("LeftArm"), 1] - 55.0)
    assert pos[1, i("LeftHand"), 1] == pytest.approx(pos[1, i("LeftArm"), 1] + 55.0)
    path = tmp_path / "tiny.bvh"
    path.write_text(text)
    clip = read_bvh(path)
    assert (clip.unit, clip.up_axis, clip.fps) == ("cm", "+y", 30.0)
    # metres, z up: the head joint is 0.58 m above the hips
    k = clip.index("Head")
    assert clip.positions[0, k, 2] - clip.positions[0, 0, 2] == pytest.approx(0.58, abs=1e-9)


def test_bvh_position_channels_replace_offsets():
    text = simple_bvh([REST]).replace("ROOT Hips\n{\n  OFFSET 0 0 0", "ROOT Hips\n{\n  OFFSET 5 5 5", 1)
    bvh = parse_bvh(text)
    pos, _ = forward_kinematics(bvh)
    np.testing.assert_allclose(pos[0, 0], [0.0, 97.0, 0.0])


@pytest.mark.parametrize(
    "text, message",
    [
        ("nothing here", "must start with HIERARCHY"),
        ("HIERARCHY ROOT Hips { OFFSET 0 0 0 CHANNELS 3 Zrotation Yrotation Xrotation }", "MOTION section missing"),
        ("HIERARCHY ROOT Hips { OFFSET 0 0 0 CHANNELS 1 Wrotation } MOTION", "unknown channels"),
        (
            "HIERARCHY ROOT Hips { OFFSET 0 0 0 CHANNELS 3 Zrotation Yrotation Xrotation } MOTION Frames: 2 "
            "Frame Time: 0.1 1 2 3",
            "expected 2 frames of 3 channels",
        ),
    ],
)
def test_bad_bvh_files_are_rejected_with_a_reason(text, message):
    with pytest.raises(ValueError, match=message):
        parse_bvh(text, "x.bvh")


def test_load_clip_rejects_other_files(tmp_path):
    p = tmp_path / "motion.txt"
    p.write_text("x")
    with pytest.raises(ValueError, match="not a motion-capture file"):
        load_clip(p)


def test_bandai_namco_files_read_as_centimetres_y_up(shared_data):
    files = sorted((shared_data / "mocap" / "bandai_namco").rglob("*.bvh"))
    assert len(files) == 100
    for f in files[::9]:
        clip = read_bvh(f)
        assert (clip.unit, clip.up_axis, clip.fps) == ("cm", "+y", 30.0), f.name
        assert len([n for n in clip.joint_names if not n.endswith("_end")]) == 22
        # a standing adult: the head joint between 1.2 and 1.8 m above the feet
        z = clip.positions[..., 2]
        head = clip.positions[:, clip.index("Head"), 2] - z.min(axis=1)
        assert 1.2 < np.median(head) < 1.8, f.name


def test_cmu_bvh_drops_its_leading_t_pose(shared_data):
    clip = read_bvh(shared_data / "mocap" / "cmu" / "01_01.bvh")
    assert (clip.unit, clip.up_axis, clip.fps) == ("cmu", "+y", 120.0)
    assert clip.n_frames == 2751
    assert len([n for n in clip.joint_names if not n.endswith("_end")]) == 31
