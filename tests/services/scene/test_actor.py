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
