import numpy as np
import pytest

from services.body.model import (
    DEFAULT_BODY,
    DEFAULT_LIMITS,
    JOINT_NAMES,
    N_DOF,
    POSE_INDEX,
    POSE_NAMES,
    anatomically_plausible,
    forward_kinematics,
    joint_distance,
    part_transforms,
    pose_distance,
    segment_transforms,
    self_collisions,
    upper_arm_directions,
    within_limits,
    wrap_angle,
)

B = DEFAULT_BODY
SY, SZ = B.shoulder_offset
UA, LA = B.upper_arm_length, B.lower_arm_length


def pose(**deg):
    p = np.zeros(N_DOF)
    for k, v in deg.items():
        p[POSE_INDEX[k]] = np.deg2rad(v)
    return p


def joints(p, root=(0.0, 0.0, 0.0)):
    return dict(zip(JOINT_NAMES, forward_kinematics(p, root)[0], strict=True))


def test_order_matches_the_paper_and_groundtruth_format():
    assert POSE_NAMES[:3] == ("torso_phi", "torso_theta", "torso_psi")
    assert POSE_NAMES[3:7] == ("l_shoulder_phi", "l_shoulder_theta", "l_shoulder_psi", "l_elbow_theta")
    assert POSE_NAMES[11:] == ("head_phi", "head_psi")
    assert JOINT_NAMES == ("torso", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")


def test_rest_pose_by_hand():
    j = joints(pose(), root=(1.0, 2.0, 1.2))
    np.testing.assert_allclose(j["torso"], [1.0, 2.0, 1.2])
    np.testing.assert_allclose(j["head"], [1.0, 2.0, 1.2 + B.neck_base + B.head_center])
    np.testing.assert_allclose(j["l_shoulder"], [1.0, 2.0 + SY, 1.2 + SZ])
    np.testing.assert_allclose(j["l_elbow"], [1.0, 2.0 + SY, 1.2 + SZ - UA])
    np.testing.assert_allclose(j["r_wrist"], [1.0, 2.0 - SY, 1.2 + SZ - UA - LA])


def test_arm_angles_by_hand():
    # abduction 90 degrees: the left arm points to the person's left (+y), the right arm to -y
    j = joints(pose(l_shoulder_phi=90, r_shoulder_phi=90))
    np.testing.assert_allclose(j["l_wrist"], [0, SY + UA + LA, SZ], atol=1e-12)
    np.testing.assert_allclose(j["r_wrist"], [0, -SY - UA - LA, SZ], atol=1e-12)
    # abduction 180: straight up
    np.testing.assert_allclose(joints(pose(l_shoulder_phi=180))["l_wrist"], [0, SY, SZ + UA + LA], atol=1e-12)
    # flexion 90: pointing forwards (+x at zero torso turn)
    np.testing.assert_allclose(joints(pose(r_shoulder_theta=90))["r_wrist"], [UA + LA, -SY, SZ], atol=1e-12)
    # elbow 90 with the arm hanging: forearm forwards
    np.testing.assert_allclose(joints(pose(l_elbow_theta=90))["l_wrist"], [LA, SY, SZ - UA], atol=1e-12)
    # twist turns the elbow's flexion plane: +90 on the left takes the forearm outwards, on the right too
    np.testing.assert_allclose(
        joints(pose(l_shoulder_psi=90, l_elbow_theta=90))["l_wrist"], [0, SY + LA, SZ - UA], atol=1e-12
    )
    np.testing.assert_allclose(
        joints(pose(r_shoulder_psi=90, r_elbow_theta=90))["r_wrist"], [0, -SY - LA, SZ - UA], atol=1e-12
    )


def test_torso_and_head_angles_by_hand():
    # a quarter turn to the left: the left shoulder moves from +y to -x
    j = joints(pose(torso_phi=90))
    np.testing.assert_allclose(j["l_shoulder"], [-SY, 0, SZ], atol=1e-12)
    # bending forwards by 90 degrees puts the head in front
    j = joints(pose(torso_theta=90))
    np.testing.assert_allclose(j["head"], [B.neck_base + B.head_center, 0, 0], atol=1e-12)
    # side bend to the right moves the head towards -y
    assert joints(pose(torso_psi=20))["head"][1] < 0
    # nodding moves the head centre forwards and down; turning leaves it in place
    j = joints(pose(head_psi=90))
    np.testing.assert_allclose(j["head"], [B.head_center, 0, B.neck_base], atol=1e-12)
    np.testing.assert_allclose(joints(pose(head_phi=60))["head"], joints(pose())["head"], atol=1e-12)


def test_segment_transforms_are_rigid_and_limbs_keep_their_lengths(rng):
    P = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(300, N_DOF))
    roots = rng.normal(size=(300, 3))
    T = segment_transforms(P, roots)
    R = T[:, :, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    J = forward_kinematics(P, roots)
    for s, e, w in ((2, 3, 4), (5, 6, 7)):
        np.testing.assert_allclose(np.linalg.norm(J[:, e] - J[:, s], axis=1), UA)
        np.testing.assert_allclose(np.linalg.norm(J[:, w] - J[:, e], axis=1), LA)
    np.testing.assert_allclose(np.linalg.norm(J[:, 2] - J[:, 5], axis=1), 2 * SY)
    np.testing.assert_allclose(J[:, 0], roots)
    assert part_transforms(P[:5]).shape == (5, 9, 4, 4)


def test_upper_arm_direction_formula_matches_kinematics(rng):
    P = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(100, N_DOF))
    P[:, :3] = 0.0
    J = forward_kinematics(P)
    d = upper_arm_directions(P)
    np.testing.assert_allclose(d[:, 0], (J[:, 3] - J[:, 2]) / UA, atol=1e-12)
    mirrored = (J[:, 6] - J[:, 5]) / UA * [1, -1, 1]
    np.testing.assert_allclose(d[:, 1], mirrored, atol=1e-12)


def test_pose_distance_is_symmetric_zero_on_identity_and_measures_translation(rng):
    P = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(50, N_DOF))
    Q = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(50, N_DOF))
    X = rng.normal(size=(50, 3))
    np.testing.assert_allclose(pose_distance(P, X, P, X), 0.0, atol=1e-15)
    np.testing.assert_allclose(pose_distance(P, X, Q, X), pose_distance(Q, X, P, X))
    shift = np.array([0.03, -0.04, 0.0])
    np.testing.assert_allclose(pose_distance(P, X, P, X + shift), 0.05)
    # by hand: raising one straight arm sideways moves elbow and wrist only
    d = pose_distance(pose(), None, pose(l_shoulder_phi=90), None)[0]
    elbow = np.hypot(UA, UA)
    wrist = np.hypot(UA + LA, UA + LA)
    np.testing.assert_allclose(d, (elbow + wrist) / 8)
    with pytest.raises(ValueError, match=r"end in shape \(8, 3\)"):
        joint_distance(np.zeros((3, 3)), np.zeros((3, 3)))


def test_torso_turn_wraps():
    np.testing.assert_allclose(
        forward_kinematics(pose(torso_phi=190)), forward_kinematics(pose(torso_phi=-170)), atol=1e-12
    )
    np.testing.assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi / 2]), [-np.pi, -np.pi, -np.pi / 2])


def test_limits_and_rules():
    assert within_limits(np.stack([pose(), pose(torso_phi=179), pose(l_elbow_theta=150)])).all()
    assert not within_limits(pose(l_elbow_theta=-10))[0]
    assert not within_limits(pose(head_phi=80))[0]
    ok = [pose(), pose(l_shoulder_phi=170), pose(r_shoulder_theta=90), pose(l_shoulder_phi=-30, l_shoulder_theta=60)]
    bad = [
        pose(l_shoulder_phi=-40, l_shoulder_theta=0),  # across the body without coming forwards
        pose(r_shoulder_phi=150, r_shoulder_theta=-60),  # raised and far behind the back
        pose(r_elbow_theta=160),  # beyond the elbow's limit
    ]
    assert anatomically_plausible(np.stack(ok)).all()
    assert not anatomically_plausible(np.stack(bad)).any()


def test_self_collisions_on_known_poses():
    colliding = [
        pose(l_shoulder_theta=30, l_elbow_theta=150, l_shoulder_psi=-90),  # forearm through the chest
        pose(l_shoulder_phi=-40, l_shoulder_theta=60, r_shoulder_phi=-40, r_shoulder_theta=60),  # arms crossed
        pose(
            r_shoulder_phi=-40, r_shoulder_theta=20, r_elbow_theta=100, r_shoulder_psi=-60
        ),  # right forearm into the belly
    ]
    free = [
        pose(),
        pose(l_shoulder_phi=90, r_shoulder_phi=90),
        pose(l_elbow_theta=90, r_elbow_theta=90),
        pose(l_shoulder_phi=170, r_shoulder_phi=170),
        pose(r_shoulder_theta=90),
        pose(torso_phi=120, torso_theta=30, head_psi=30),
    ]
    assert self_collisions(np.stack(colliding)).tolist() == [True] * len(colliding)
    assert self_collisions(np.stack(free)).tolist() == [False] * len(free)
    with pytest.raises(ValueError, match="tolerance"):
        self_collisions(pose(), tolerance=1.5)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match=r"shape \(N, 13\)"):
        forward_kinematics(np.zeros((2, 12)))
    with pytest.raises(ValueError, match=r"roots must have shape \(2, 3\)"):
        forward_kinematics(np.zeros((2, 13)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        forward_kinematics(np.full(13, np.nan))
    with pytest.raises(ValueError, match="scale must be positive"):
        B.scaled(0)


def test_scaled_body_scales_joint_positions(rng):
    P = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(20, N_DOF))
    big = B.scaled(1.1)
    np.testing.assert_allclose(forward_kinematics(P, None, big), 1.1 * forward_kinematics(P), atol=1e-12)
