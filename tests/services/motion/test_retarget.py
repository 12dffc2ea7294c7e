import numpy as np
import pytest

from services.body.model import DEFAULT_BODY, POSE_INDEX, forward_kinematics, within_limits, wrap_angle
from services.motion.bvh import read_bvh
from services.motion.clips import load_clip
from services.motion.retarget import arm_angles, find_joints, retarget, torso_angles, torso_frames
from services.motion.skeleton import MocapClip
from tests.services.motion.samples import LEFT_ARM_UP, LEFT_ELBOW_BENT, REST, RIGHT_ARM_FORWARD, frame, simple_bvh


def _deg(m, name):
    return np.rad2deg(m.angles[:, POSE_INDEX[name]])


@pytest.fixture
def tiny(tmp_path):
    turned = frame(Hips=(0.0, 90.0, 0.0))
    path = tmp_path / "tiny.bvh"
    path.write_text(simple_bvh([REST, LEFT_ARM_UP, RIGHT_ARM_FORWARD, LEFT_ELBOW_BENT, turned], frame_time=0.05))
    return retarget(read_bvh(path), fps=20.0)


def test_hand_made_poses_retarget_to_the_expected_angles(tiny):
    assert tiny.n_frames == 5
    # rest: arms hang, elbows straight
    assert abs(_deg(tiny, "l_shoulder_phi")[0]) < 1 and abs(_deg(tiny, "r_shoulder_theta")[0]) < 1
    # left arm straight up sideways: abduction 180
    assert _deg(tiny, "l_shoulder_phi")[1] == pytest.approx(180.0, abs=0.5)
    # right arm straight forwards: flexion 90
    assert _deg(tiny, "r_shoulder_theta")[2] == pytest.approx(90.0, abs=0.5)
    # forearm forwards with the upper arm hanging: elbow 90, no twist
    assert _deg(tiny, "l_elbow_theta")[3] == pytest.approx(90.0, abs=0.5)
    assert _deg(tiny, "l_shoulder_psi")[3] == pytest.approx(0.0, abs=0.5)
    # the file faces +z, which becomes -y in the world; turning the hips by 90 about the vertical
    assert np.rad2deg(wrap_angle(tiny.angles[0, 0])) == pytest.approx(-90.0, abs=0.5)
    assert np.rad2deg(tiny.angles[4, 0] - tiny.angles[0, 0]) == pytest.approx(90.0, abs=0.5)


def test_raised_arm_in_the_file_is_a_raised_arm_in_the_model(tiny):
    J = forward_kinematics(tiny.angles[1], np.zeros(3))[0]
    # left wrist straight above the left shoulder by the model's arm length
    assert J[4, 2] - J[2, 2] == pytest.approx(DEFAULT_BODY.upper_arm_length + DEFAULT_BODY.lower_arm_length, abs=1e-3)
    J = forward_kinematics(tiny.angles[2], np.zeros(3))[0]
    forward = np.array([np.cos(tiny.angles[2, 0]), np.sin(tiny.angles[2, 0]), 0.0])
    assert (J[7] - J[5]) @ forward == pytest.approx(0.55, abs=1e-3)


def test_model_angles_survive_a_round_trip_through_joint_positions(rng):
    # joints made by the model itself, then read back as a capture skeleton
    n = 50
    P = np.zeros((n, 13))
    P[:, 0] = rng.uniform(-3, 3, n)
    P[:, 1] = np.deg2rad(rng.uniform(-10, 40, n))
    P[:, 2] = np.deg2rad(rng.uniform(-20, 20, n))
    for first in (3, 7):
        P[:, first] = np.deg2rad(rng.uniform(0, 150, n))
        P[:, first + 1] = np.deg2rad(rng.uniform(-40, 80, n))
        P[:, first + 2] = np.deg2rad(rng.uniform(-80, 80, n))
        P[:, first + 3] = np.deg2rad(rng.uniform(30, 140, n))
    J = forward_kinematics(P, np.zeros(3))
    from services.body.model import segment_transforms

    T = segment_transforms(P, np.zeros(3))
    pelvis = T[:, 0, :3, 3] - T[:, 0, :3, 2] * 0.27
    R = torso_frames(pelvis, T[:, 1, :3, 3], J[:, 2], J[:, 5])
    np.testing.assert_allclose(R, T[:, 0, :3, :3], atol=1e-9)
    ang = torso_angles(R)
    np.testing.assert_allclose(wrap_angle(ang[:, 0] - P[:, 0]), 0.0, atol=1e-9)
    np.testing.assert_allclose(ang[:, 1:], P[:, 1:3], atol=1e-9)
    np.testing.assert_allclose(arm_angles(R, J[:, 2], J[:, 3], J[:, 4], 1.0), P[:, 3:7], atol=1e-7)
    np.testing.assert_allclose(arm_angles(R, J[:, 5], J[:, 6], J[:, 7], -1.0), P[:, 7:11], atol=1e-7)


def test_the_captured_upper_body_is_the_pelvis_frame_when_neutral_and_turns_as_captured(tmp_path):
    from scipy.spatial.transform import Rotation

    frames = [REST] * 6 + [frame(Spine=(0.0, 0.0, 40.0)), frame(LeftShoulder=(25.0, 0.0, 0.0))]
    path = tmp_path / "u.bvh"
    path.write_text(simple_bvh(frames, frame_time=0.05))
    m = retarget(read_bvh(path), fps=20.0)
    u, Y = m.upper, m.pelvis_rot
    # the file faces +z (world -y), its left is +x
    np.testing.assert_allclose(Y[0], [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-12)
    for R in (u.abdomen, u.chest, u.head, u.clavicles[:, 0], u.clavicles[:, 1], u.arms[:, 0, 0], u.arms[:, 1, 2]):
        np.testing.assert_allclose(R[:6], Y[:6], atol=1e-12)
    np.testing.assert_allclose(u.limbs[:6, :, :2], np.tile([0.0, 0.0, -1.0], (6, 2, 2, 1)), atol=1e-12)
    # the chest bent forwards at the chest joint: chest, head, clavicles and arms turn, the abdomen not
    bend = Rotation.from_rotvec([np.deg2rad(40.0), 0.0, 0.0]).as_matrix()  # about the left (+x) axis
    np.testing.assert_allclose(u.abdomen[6], Y[6], atol=1e-12)
    for R in (u.chest[6], u.head[6], u.clavicles[6, 0], u.arms[6, 0, 1]):
        np.testing.assert_allclose(R, bend @ Y[6], atol=1e-12)
    # the left clavicle raised about the forward (-y) axis: only the left shoulder's chain turns
    shrug = Rotation.from_rotvec([0.0, -np.deg2rad(25.0), 0.0]).as_matrix()
    np.testing.assert_allclose(u.clavicles[7, 0], shrug @ Y[7], atol=1e-12)
    np.testing.assert_allclose(u.clavicles[7, 1], Y[7], atol=1e-12)
    np.testing.assert_allclose(u.limbs[7, 0, 0], shrug @ [0.0, 0.0, -1.0], atol=1e-12)


def test_missing_joints_are_named():
    clip = MocapClip(
        "odd", "bvh", ("a", "b"), (-1, 0), np.zeros((2, 2, 3)), np.tile(np.eye(3), (2, 2, 1, 1)), 30.0, "m", "+z"
    )
    with pytest.raises(ValueError, match=r"odd: cannot find the arms .*\(joints: a, b\)"):
        find_joints(clip)


DIALECTS = [
    ("bandai_namco/dataset-2/dataset-2_raise-up-left-hand_normal_001.bvh", "l"),
    ("bandai_namco/dataset-2/dataset-2_raise-up-right-hand_normal_001.bvh", "r"),
    ("bandai_namco/dataset-1/dataset-1_byebye_happy_001.bvh", "l"),
    ("cmu/01_01.bvh", "l"),
    ("cmu/01_01.amc", "r"),
    ("cmu/11_01.amc", "l"),
]


@pytest.mark.parametrize("rel, side", DIALECTS)
def test_retargeting_keeps_limb_directions_on_chosen_frames(shared_data, rel, side):
    """The model's upper arm and forearm point where the capture's do (frames of highest and lowest hand)."""
    clip = load_clip(shared_data / "mocap" / rel)
    m = retarget(clip, fps=20.0)
    P = m.angles.copy()
    P[:, 0] = wrap_angle(P[:, 0])
    assert within_limits(P).all()
    j = find_joints(clip)
    from services.motion.retarget import resample_clip

    pos, _ = resample_clip(clip, 20.0)
    sh, el, wr = (pos[:, j[f"{side}_{n}"]] for n in ("shoulder", "elbow", "wrist"))
    height = wr[:, 2] - sh[:, 2]
    chosen = sorted({int(np.argmax(height)), int(np.argmin(height)), m.n_frames // 2})
    model = forward_kinematics(m.angles[chosen], np.zeros(3))
    k = 2 if side == "l" else 5
    for f, J in zip(chosen, model, strict=True):
        for (a, b), (ma, mb) in (((sh, el), (k, k + 1)), ((el, wr), (k + 1, k + 2))):
            d = b[f] - a[f]
            md = J[mb] - J[ma]
            cos = d @ md / np.linalg.norm(d) / np.linalg.norm(md)
            assert cos > 0.97, (rel, f, cos)
    # a hand raised above the shoulder in the capture is raised as far (relative to the arm's
    # length) above the shoulder in the model
    top = int(np.argmax(height))
    J = forward_kinematics(m.angles[top], np.zeros(3))[0]
    arm = np.linalg.norm(el[top] - sh[top]) + np.linalg.norm(wr[top] - el[top])
    model_arm = DEFAULT_BODY.upper_arm_length + DEFAULT_BODY.lower_arm_length
    if height[top] > 0:
        assert (J[k + 2, 2] - J[k, 2]) / model_arm == pytest.approx(height[top] / arm, abs=0.1)
    if "raise-up" in rel or "byebye" in rel:
        assert height[top] > 0.05 and J[k + 2, 2] > J[k, 2] + 0.05


@pytest.mark.parametrize(
    "rel", ["bandai_namco/dataset-2/dataset-2_walk_normal_001.bvh", "cmu/02_01.amc", "cmu/01_01.bvh"]
)
def test_walking_goes_the_way_the_torso_faces(shared_data, rel):
    m = retarget(load_clip(shared_data / "mocap" / rel), fps=20.0)
    v = np.diff(m.pelvis[:, :2], axis=0) * m.fps
    speed = np.linalg.norm(v, axis=1)
    moving = speed > 0.5
    facing = np.stack([np.cos(m.angles[1:, 0]), np.sin(m.angles[1:, 0])], axis=1)
    cos = np.sum(v * facing, axis=1)[moving] / speed[moving]
    assert moving.sum() > 10 and np.median(cos) > 0.9
    assert 0.7 < m.leg_length < 1.0
