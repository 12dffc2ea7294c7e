"""Joints found by the skeleton's structure, whatever the file calls them.

The fixtures under ``tests/data/mocap`` are hand-written, one per naming: Bandai Namco (``bandai.bvh``:
``joint_Root``, six channels on every joint, ``Shoulder_L/UpperArm_L/LowerArm_L/Hand_L``), CMU BVH
(``cmu.bvh``: T-pose, CMU units, ``LeftShoulder/LeftArm/LeftForeArm/LeftHand`` with fingers and
zero-length joints), CMU ASF/AMC (``asf/86.asf``, ``asf/86_01.amc``: ``lclavicle/lhumerus/lradius/
lwrist``), 3ds Max / MotionBuilder (``motionbuilder.bvh``: inches, ``LeftCollar/LeftShoulder/
LeftElbow/LeftWrist``, ``LeftHip/LeftKnee/LeftAnkle`` with no toe joint), Mixamo (``mixamo.bvh``:
T-pose, ``mixamorig:LeftShoulder`` the clavicle, ``mixamorig:LeftArm`` the upper arm, fingers,
``HeadTop_End``) and meaningless names (``numbered.bvh``: ``joint1..joint21``, metres, z up, facing
+y, the right arm listed first). All but the last are y up, facing +z, with the left side at +x.

Every file has the same four frames: arms down; the left arm raised sideways 160 degrees; the left
arm raised forwards 90 degrees; the right arm raised sideways 160 degrees.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.body.model import POSE_INDEX, forward_kinematics
from services.motion.bvh import read_bvh
from services.motion.clips import load_clip
from services.motion.retarget import find_joints, retarget
from services.motion.structure import body_joints, head_joint

DATA = Path(__file__).resolve().parents[2] / "data" / "mocap"

FIXTURES = {
    "bandai.bvh": ("UpperArm_L", "LowerArm_L", "Hand_L", "UpperLeg_L", "Toes_L", "Head"),
    "cmu.bvh": ("LeftArm", "LeftForeArm", "LeftHand", "LeftUpLeg", "LeftToeBase", "Head"),
    "asf/86_01.amc": ("lhumerus", "lradius", "lwrist", "lfemur", "ltoes", "head"),
    "motionbuilder.bvh": ("LeftShoulder", "LeftElbow", "LeftWrist", "LeftHip", "LeftAnkle_end", "Head"),
    "mixamo.bvh": (
        "mixamorig:LeftArm",
        "mixamorig:LeftForeArm",
        "mixamorig:LeftHand",
        "mixamorig:LeftUpLeg",
        "mixamorig:LeftToeBase",
        "mixamorig:Head",
    ),
    "numbered.bvh": ("joint11", "joint12", "joint13", "joint18", "joint21", "joint9"),
}


def _deg(m, name):
    return np.rad2deg(m.angles[:, POSE_INDEX[name]])


@pytest.mark.parametrize("rel", FIXTURES)
def test_each_naming_finds_the_left_arm_leg_and_head(rel):
    clip = load_clip(DATA / rel)
    j = find_joints(clip)
    found = tuple(clip.joint_names[j[k]] for k in ("l_shoulder", "l_elbow", "l_wrist", "l_hip", "l_toe", "head"))
    assert found == FIXTURES[rel]


@pytest.mark.parametrize("rel", FIXTURES)
def test_a_raised_arm_in_the_file_is_a_raised_arm_in_the_model(rel):
    clip = load_clip(DATA / rel)
    m = retarget(clip, fps=clip.fps)
    assert m.n_frames == 4
    lphi, ltheta = _deg(m, "l_shoulder_phi"), _deg(m, "l_shoulder_theta")
    rphi, rtheta = _deg(m, "r_shoulder_phi"), _deg(m, "r_shoulder_theta")
    # arms down
    assert max(abs(lphi[0]), abs(ltheta[0]), abs(rphi[0]), abs(rtheta[0])) < 5
    # the left arm raised sideways, the right one down (not mirrored)
    assert lphi[1] == pytest.approx(160, abs=5) and abs(ltheta[1]) < 5
    assert abs(rphi[1]) < 5 and abs(rtheta[1]) < 5
    # the left arm raised forwards, the right one down
    assert ltheta[2] == pytest.approx(90, abs=5)
    assert abs(rphi[2]) < 5 and abs(rtheta[2]) < 5
    # the right arm raised sideways, the left one down
    assert rphi[3] == pytest.approx(160, abs=5) and abs(rtheta[3]) < 5
    assert abs(lphi[3]) < 5 and abs(ltheta[3]) < 5
    # and in the model's joints: the left wrist above the left shoulder, out to the body's left;
    # then in front of it
    J = forward_kinematics(m.angles, np.zeros(3))
    phi = m.angles[:, 0]
    left = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=1)
    forward = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
    arm = J[1, 4] - J[1, 2]
    assert arm[2] > 0.4 and arm @ left[1] > 0.1
    assert (J[2, 4] - J[2, 2]) @ forward[2] > 0.5
    assert J[3, 7, 2] - J[3, 5, 2] > 0.4 and (J[3, 7] - J[3, 5]) @ left[3] < -0.1


def test_the_unnamed_skeleton_is_read_upright_from_its_structure():
    # no joint is named like a head: the up axis comes from the head found by structure
    clip = read_bvh(DATA / "numbered.bvh")
    assert clip.up_axis == "+z"
    assert clip.joint_names[head_joint(clip.joint_names, clip.parents, clip.positions)] == "joint9"


def _numbered():
    clip = read_bvh(DATA / "numbered.bvh")
    return list(clip.joint_names), clip.parents, clip.positions


def test_names_decide_left_from_right_where_they_say():
    names, parents, pos = _numbered()
    # name the geometrically left arm (joints 10-13) as the right one, 3ds Max Biped style
    parts = ("Clavicle", "UpperArm", "Forearm", "Hand")
    for k, part in zip((10, 11, 12, 13), parts, strict=True):
        names[names.index(f"joint{k}")] = f"Bip01 R {part}"
    for k, part in zip((4, 5, 6, 7), parts, strict=True):
        names[names.index(f"joint{k}")] = f"Bip01 L {part}"
    j = body_joints(tuple(names), parents, pos)
    assert names[j["l_shoulder"]] == "Bip01 L UpperArm" and names[j["r_wrist"]] == "Bip01 R Hand"
    # the legs, unnamed, still follow the geometry
    assert names[j["l_hip"]] == "joint18"


def test_a_skeleton_that_does_not_show_its_facing_is_refused():
    names, parents, pos = _numbered()
    pos = pos.copy()
    for toe, ankle in (("joint17", "joint16"), ("joint21", "joint20")):
        t, a, end = names.index(toe), names.index(ankle), names.index(f"{toe}_end")
        pos[:, t] = pos[:, a] - [0.0, 0.0, 0.1]
        pos[:, end] = pos[:, t] - [0.0, 0.0, 0.05]
    with pytest.raises(ValueError, match=r"cannot tell left from right.*\(joints: joint1, joint2"):
        body_joints(tuple(names), parents, pos, "flatfoot")


def _cut(rel, drop):
    """The fixture's clip without the joints whose names contain ``drop`` and all below them, named ``cut``."""
    clip = load_clip(DATA / rel)
    keep: list[int] = []
    for k, (n, p) in enumerate(zip(clip.joint_names, clip.parents, strict=True)):
        if drop not in n and (p < 0 or p in keep):
            keep.append(k)
    parents = tuple(keep.index(clip.parents[k]) if clip.parents[k] >= 0 else -1 for k in keep)
    names = tuple(clip.joint_names[k] for k in keep)
    return replace(
        clip,
        name="cut",
        joint_names=names,
        parents=parents,
        positions=clip.positions[:, keep],
        rotations=clip.rotations[:, keep],
    )


def test_a_file_without_arms_is_refused_naming_its_joints():
    clip = _cut("motionbuilder.bvh", "Collar")
    with pytest.raises(ValueError) as err:
        find_joints(clip)
    msg = str(err.value)
    assert msg.startswith("cut: cannot find the arms")
    assert msg.endswith(f"(joints: {', '.join(clip.joint_names)})")
    assert "Hips, LeftHip, LeftKnee" in msg and "Neck, Head, Head_end)" in msg


def test_arms_too_short_for_an_elbow_are_refused():
    # the Mixamo fixture with its hands cut off: shoulder and elbow, no wrist
    with pytest.raises(ValueError, match=r"too few joints for shoulder, elbow and wrist.*\(joints: mixamorig:Hips"):
        find_joints(_cut("mixamo.bvh", "Hand"))


def test_bad_positions_are_refused():
    with pytest.raises(ValueError, match=r"expected positions \(F, 2, 3\)"):
        body_joints(("a", "b"), (-1, 0), np.zeros((3, 2, 2)))


REAL = [
    "bandai_namco/dataset-2/dataset-2_raise-up-left-hand_normal_001.bvh",
    "bandai_namco/dataset-1/dataset-1_byebye_happy_001.bvh",
    "cmu/01_01.bvh",
    "cmu/01_01.amc",
    "cmu/11_01.amc",
]


@pytest.mark.parametrize("rel", REAL)
def test_real_skeletons_give_the_same_joints_with_their_names_taken_away(shared_data, rel):
    """Names only disambiguate: the structure and the geometry alone find the same joints."""
    clip = load_clip(shared_data / "mocap" / rel)
    named = find_joints(clip)
    anonymous = body_joints(tuple(f"j{k}" for k in range(len(clip.joint_names))), clip.parents, clip.positions)
    assert anonymous == named
