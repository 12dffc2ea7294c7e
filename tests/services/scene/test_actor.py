import numpy as np
import pytest

from services.body.model import DEFAULT_BODY, body_mesh, forward_kinematics
from services.motion.procedural import procedural_motion
from services.scene.actor import (
    BONES,
    ActorShape,
    Fabric,
    bind_motion,
    fabric_tile,
    pose_actor,
    random_actor,
    random_shape,
    skin,
)
from tests.services.motion.samples import capture_sample, expected_capture_joints


def test_proportions_vary_within_ten_percent():
    d = ActorShape()
    shapes = [random_shape(np.random.default_rng(s)) for s in range(200)]
    scale = np.array([s.scale for s in shapes])
    assert scale.min() >= 0.9 and scale.max() <= 1.1 and scale.std() > 0.04
    for field in ("shoulder_half_width", "upper_arm", "lower_arm", "thigh", "shin"):
        rel = np.array([getattr(s, field) / (getattr(d, field) * s.scale) for s in shapes])
        assert rel.min() >= 0.9 - 1e-12 and rel.max() <= 1.1 + 1e-12, field
    stature = np.array([s.stature for s in shapes])
    assert stature.min() > 1.45 and stature.max() < 2.0


def test_ground_truth_is_the_actors_own_joints_and_the_angles_reproduce_them():
    actor = random_actor(11)
    m = procedural_motion(3.0, seed=5)
    pose = pose_actor(actor.shape, m, mesh=actor.mesh)
    body = actor.shape.body_model()
    np.testing.assert_allclose(forward_kinematics(pose.angles, pose.roots, body), pose.joints, atol=1e-12)
    # the actor's joints are not the generic model's
    generic = forward_kinematics(pose.angles, pose.roots, DEFAULT_BODY)
    assert np.linalg.norm(generic - pose.joints, axis=-1).max() > 0.005
    # shoulder and elbow joints sit at the bone origins of the skinned skeleton
    np.testing.assert_allclose(pose.joints[:, 2], pose.transforms[:, BONES.index("l_upper_arm"), :3, 3])
    np.testing.assert_allclose(pose.joints[:, 6], pose.transforms[:, BONES.index("r_forearm"), :3, 3])


def test_bind_pose_skinning_reproduces_the_mesh_and_weights_sum_to_one():
    actor = random_actor(2)
    mesh = actor.mesh
    np.testing.assert_allclose(mesh.weights.sum(axis=1), 1.0)
    bind = pose_actor(actor.shape, bind_motion(actor.shape), ground=False)
    v, n = skin(mesh, bind.transforms[0])
    np.testing.assert_allclose(v, mesh.vertices, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    # far more detailed than the estimation model's superquadrics
    assert len(mesh.faces) > 3 * len(body_mesh().faces)


def test_feet_stay_on_the_floor():
    actor = random_actor(4)
    pose = pose_actor(actor.shape, procedural_motion(4.0, seed=9, actions=("walk",)), mesh=actor.mesh)
    lows = [skin(actor.mesh, T)[0][actor.mesh.shoe, 2].min() for T in pose.transforms]
    np.testing.assert_allclose(lows, 0.0, atol=1e-9)
    tops = [skin(actor.mesh, T)[0][:, 2].max() for T in pose.transforms[::10]]
    assert np.all(np.abs(np.array(tops) - actor.shape.stature) < 0.12)


def test_the_same_seed_makes_the_same_actor():
    a, b = random_actor(7), random_actor(7)
    assert a.to_dict() == b.to_dict()
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.texture, b.mesh.texture)
    assert random_actor(8).to_dict() != a.to_dict()


def test_outfits_include_the_arms_in_the_torsos_colour_case():
    outfits = [random_actor(s, detail="low").outfit for s in range(40)]
    assert any(o.arms_match_torso for o in outfits) and not all(o.arms_match_torso for o in outfits)
    assert {o.top_fabric.pattern for o in outfits} >= {"plain", "hstripes", "checks"}


@pytest.mark.parametrize("pattern", ["plain", "hstripes", "vstripes", "checks", "dots"])
def test_fabric_tiles_show_their_pattern(pattern):
    f = Fabric(pattern, (200, 30, 30), (20, 20, 200), 0.05)
    tile = fabric_tile(f, 1.0, 1.0, np.random.default_rng(0))
    blue = tile[..., 2] > 100
    if pattern == "plain":
        assert not blue.any()
    else:
        assert 0.1 < blue.mean() < 0.6
    if pattern == "hstripes":
        assert blue.all(axis=1).sum() > 50  # whole rows of the second colour


# -- the captured skeleton ------------------------------------------------------------------------------
def test_a_capture_driven_actors_joints_are_the_captured_skeletons(tmp_path):
    m = capture_sample(tmp_path)
    actor = random_actor(3)
    pose = pose_actor(actor.shape, m, ground=False, mesh=actor.mesh, skeleton="capture")
    assert pose.skeleton == "capture"
    np.testing.assert_allclose(pose.joints, expected_capture_joints(actor.shape), atol=1e-9)
    # the shrug lifts the left shoulder 8 cm above where the model keeps it
    model = pose_actor(actor.shape, m, ground=False, mesh=actor.mesh)
    assert pose.joints[7, 2, 2] - model.joints[7, 2, 2] > 0.06
    np.testing.assert_allclose(pose.joints[:6], model.joints[:6], atol=1e-9)


def test_the_model_pose_approximation_error_is_reported_and_bounded(tmp_path):
    m = capture_sample(tmp_path)
    actor = random_actor(3)
    pose = pose_actor(actor.shape, m, ground=False, mesh=actor.mesh, skeleton="capture")
    # neutral frames and the bend (within the torso's limits) the model follows; the shrug it cannot
    assert np.all(pose.fit_errors[[0, 5, 6, 9]] < 1e-4)
    assert 0.005 < pose.fit_errors[7] < 0.03
    np.testing.assert_allclose(
        np.linalg.norm(
            forward_kinematics(pose.angles, pose.roots, actor.shape.body_model()) - pose.joints, axis=-1
        ).mean(axis=-1),
        pose.fit_errors,
        atol=1e-12,
    )
    assert pose_actor(actor.shape, m, ground=False).fit_errors is None


def test_capture_skinning_matches_the_rigid_skinning_on_a_model_pose_and_lifts_a_shrug(tmp_path):
    actor = random_actor(6)
    mesh = actor.mesh
    np.testing.assert_allclose(mesh.capture_weights.sum(axis=1), 1.0)
    bind = pose_actor(actor.shape, bind_motion(actor.shape), ground=False)
    np.testing.assert_allclose(skin(mesh, bind.transforms[0], capture=True)[0], mesh.vertices, atol=1e-9)
    walk = pose_actor(actor.shape, procedural_motion(1.0, seed=2), mesh=mesh)
    for T in walk.transforms[::7]:
        np.testing.assert_allclose(skin(mesh, T, capture=True)[0], skin(mesh, T)[0], atol=1e-9)
    m = capture_sample(tmp_path)
    shrug = pose_actor(actor.shape, m, ground=False, mesh=mesh, skeleton="capture")
    rest = skin(mesh, shrug.transforms[0], capture=True)[0]
    lifted = skin(mesh, shrug.transforms[7], capture=True)[0]
    # the top of the left shoulder (torso garment near the joint) rises with the clavicle; the right stays
    sh = shrug.joints[0, 2]
    near = (np.linalg.norm(rest - sh, axis=1) < 0.08) & (rest[:, 2] > sh[2])
    assert near.sum() > 20 and np.median(lifted[near, 2] - rest[near, 2]) > 0.03
    sh_r = shrug.joints[0, 5]
    near_r = (np.linalg.norm(rest - sh_r, axis=1) < 0.08) & (rest[:, 2] > sh_r[2])
    np.testing.assert_allclose(lifted[near_r], rest[near_r], atol=1e-9)


def _bvh_reference(path):
    """Joint positions (F, J, 3), world metres z up, straight from a y-up centimetre BVH file, and the names.

    Independent of services.motion: rotations composed with SciPy in the channels' order.
    """
    from scipy.spatial.transform import Rotation

    tokens = path.read_text().split()
    names, parents, offsets, channels, stack = [], [], [], [], []
    i = 0
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            names.append(names[stack[-1]] + "_end")
            parents.append(stack[-1])
            i += 2
        elif t == "{":
            stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            offsets.append([float(x) for x in tokens[i + 1 : i + 4]])
            channels.append([])
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels[-1] = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            i += 1
    n_frames = int(tokens[i + 2])
    values = np.array(tokens[i + 6 :], dtype=float).reshape(n_frames, -1)
    P = np.zeros((n_frames, len(names), 3))
    for f in range(n_frames):
        col, G = 0, [None] * len(names)
        for j, chans in enumerate(channels):
            t = np.array(offsets[j])
            rot_axes, angles = "", []
            for c in chans:
                if c.endswith("position"):
                    t["XYZ".index(c[0])] = values[f, col]
                else:
                    rot_axes += c[0]
                    angles.append(values[f, col])
                col += 1
            R = Rotation.from_euler(rot_axes, angles, degrees=True).as_matrix() if rot_axes else np.eye(3)
            p = parents[j]
            if p < 0:
                G[j], P[f, j] = R, t
            else:
                G[j], P[f, j] = G[p] @ R, P[f, p] + G[p] @ t
    A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return P @ A.T * 0.01, names


def test_a_real_clips_arms_are_the_captured_arms_at_the_actors_lengths(shared_data):
    from services.motion.bvh import read_bvh
    from services.motion.retarget import retarget

    path = shared_data / "mocap" / "bandai_namco" / "dataset-2" / "dataset-2_wave-right-hand_youthful_001.bvh"
    clip = read_bvh(path)
    ref, names = _bvh_reference(path)
    assert clip.n_frames == len(ref)
    m = retarget(clip, clip.fps)
    actor = random_actor(9)
    pose = pose_actor(actor.shape, m, ground=False, mesh=actor.mesh, skeleton="capture")
    for side, first in (("L", 2), ("R", 5)):
        sh, el, wr = (ref[:, names.index(f"{b}_{side}")] for b in ("UpperArm", "LowerArm", "Hand"))
        for a, b, ra, rb, length in (
            (first, first + 1, sh, el, actor.shape.upper_arm),
            (first + 1, first + 2, el, wr, actor.shape.lower_arm),
        ):
            bone = pose.joints[:, b] - pose.joints[:, a]
            np.testing.assert_allclose(np.linalg.norm(bone, axis=1), length, atol=1e-9)
            captured = (rb - ra) / np.linalg.norm(rb - ra, axis=1, keepdims=True)
            np.testing.assert_allclose(bone / length, captured, atol=1e-9)
    # the clip's own model pose error, as synth reports it: small, but not zero
    assert 1e-4 < pose.fit_errors.mean() < 0.01 and pose.fit_errors.max() < 0.03
