"""A small hand-written BVH (CMU-like names, centimetres, y up, facing +z, left = +x) for tests."""

from __future__ import annotations

import numpy as np

HIERARCHY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LeftUpLeg
  {
    OFFSET 9 -5 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftLeg
    {
      OFFSET 0 -44 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT LeftFoot
      {
        OFFSET 0 -43 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT LeftToeBase
        {
          OFFSET 0 -5 14
          CHANNELS 3 Zrotation Yrotation Xrotation
          End Site
          {
            OFFSET 0 0 5
          }
        }
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -9 -5 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT RightLeg
    {
      OFFSET 0 -44 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT RightFoot
      {
        OFFSET 0 -43 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT RightToeBase
        {
          OFFSET 0 -5 14
          CHANNELS 3 Zrotation Yrotation Xrotation
          End Site
          {
            OFFSET 0 0 5
          }
        }
      }
    }
  }
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT Neck
    {
      OFFSET 0 40 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT Head
      {
        OFFSET 0 8 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        End Site
        {
          OFFSET 0 18 0
        }
      }
    }
    JOINT LeftShoulder
    {
      OFFSET 3 36 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT LeftArm
      {
        OFFSET 15 0 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT LeftForeArm
        {
          OFFSET 0 -29 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT LeftHand
          {
            OFFSET 0 -26 0
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET 0 -15 0
            }
          }
        }
      }
    }
    JOINT RightShoulder
    {
      OFFSET -3 36 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT RightArm
      {
        OFFSET -15 0 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT RightForeArm
        {
          OFFSET 0 -29 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT RightHand
          {
            OFFSET 0 -26 0
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET 0 -15 0
            }
          }
        }
      }
    }
  }
}
"""

# channel layout: Hips 6, then 3 per joint in file order:
# LUpLeg LLeg LFoot LToe RUpLeg RLeg RFoot RToe Spine Neck Head LShoulder LArm LForeArm LHand
# RShoulder RArm RForeArm RHand  (19 joints x 3)
_N_JOINTS = 19
_INDEX = {
    name: k
    for k, name in enumerate(
        [
            "LeftUpLeg",
            "LeftLeg",
            "LeftFoot",
            "LeftToeBase",
            "RightUpLeg",
            "RightLeg",
            "RightFoot",
            "RightToeBase",
            "Spine",
            "Neck",
            "Head",
            "LeftShoulder",
            "LeftArm",
            "LeftForeArm",
            "LeftHand",
            "RightShoulder",
            "RightArm",
            "RightForeArm",
            "RightHand",
        ]
    )
}


def frame(root=(0.0, 97.0, 0.0), **rotations: tuple[float, float, float]) -> list[float]:
    """One motion line: root position (cm) and (Z, Y, X) degrees per named joint (zero elsewhere)."""
    values = [*root, 0.0, 0.0, 0.0] + [0.0] * (3 * _N_JOINTS)
    for name, zyx in rotations.items():
        if name == "Hips":
            values[3:6] = list(zyx)
            continue
        k = 6 + 3 * _INDEX[name]
        values[k : k + 3] = list(zyx)
    return values


def simple_bvh(frames: list[list[float]], frame_time: float = 1 / 30) -> str:
    """BVH text of the test skeleton with the given motion lines."""
    lines = [HIERARCHY + "MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time:.6f}"]
    lines += [" ".join(f"{v:g}" for v in f) for f in frames]
    return "\n".join(lines) + "\n"


REST = frame()
LEFT_ARM_UP = frame(LeftArm=(180.0, 0.0, 0.0))
"""The left arm raised sideways straight up (rotated about the forward axis)."""
RIGHT_ARM_FORWARD = frame(RightArm=(0.0, 0.0, -90.0))
"""The right arm raised straight forwards."""
LEFT_ELBOW_BENT = frame(LeftForeArm=(0.0, 0.0, -90.0))
"""The left forearm pointing forwards, the upper arm hanging."""


CAPTURE_FRAMES = [REST] * 6 + [frame(Spine=(0.0, 0.0, 40.0)), frame(LeftShoulder=(25.0, 0.0, 0.0))] + [REST] * 2
"""Six neutral frames, then the chest bent 40 degrees forwards at the chest joint, then the left
clavicle raised 25 degrees (a shrug), then two neutral frames."""


def _rot(axis, degrees):
    """Rotation about a world axis (independent of the code under test)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.deg2rad(degrees) * np.asarray(axis, dtype=float)).as_matrix()


def capture_sample(tmp_path):
    """The sample skeleton: six neutral frames, then the chest bent 40 degrees forwards at the
    chest joint, then the left clavicle raised 25 degrees (a shrug), then neutral again."""
    from services.motion.bvh import read_bvh
    from services.motion.retarget import retarget

    path = tmp_path / "capture.bvh"
    path.write_text(simple_bvh(CAPTURE_FRAMES, frame_time=0.05))
    return retarget(read_bvh(path), 20.0)


def expected_capture_joints(shape):
    """The sample's joints at ``shape``'s size, worked out by hand: (10, 8, 3) world metres.

    The sample faces world -y (file +z), its left is +x; its hip-joint centre is 0.92 m up and its
    hip-to-ankle length 0.87 m, so the actor's hip centre is at 0.92 * leg_length / 0.87.
    """
    fwd, left, up = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    hips = up * 0.92 * shape.leg_length / 0.87
    drop = shape.shoulder_height - shape.neck_base
    out = []
    for k in range(10):
        chest = _rot(left, 40.0) if k == 6 else np.eye(3)  # forwards: up turns towards -y
        l_clav = _rot(-fwd, -25.0) @ chest if k == 7 else chest  # about forwards, left towards up
        torso = hips + shape.pelvis_drop * up
        neck = torso + shape.neck_base * chest @ up
        joints = [torso, neck + shape.head_center * chest @ up]
        for clav, sgn in ((l_clav, 1.0), (chest, -1.0)):
            sh = neck + clav @ (sgn * shape.shoulder_half_width * left + drop * up)
            el = sh + shape.upper_arm * clav @ -up
            joints += [sh, el, el + shape.lower_arm * clav @ -up]
        out.append(joints)
    return np.asarray(out)
