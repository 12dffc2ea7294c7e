import numpy as np
import pytest

from services.motion.asf_amc import find_asf, parse_amc, parse_asf, read_asf_amc
from services.motion.clips import load_clip
from services.motion.retarget import find_joints

ASF = """:version 1.10
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lhumerus
     direction 0 -1 0
     length 10
     axis 0 0 0 XYZ
    dof rx ry rz
    limits (-180 180)
           (-180 180)
           (-180 180)
  end
  begin
     id 2
     name lradius
     direction 0 -1 0
     length 5
     axis 0 0 90 XYZ
    dof rx
    limits (-10 170)
  end
:hierarchy
  begin
    root lhumerus
    lhumerus lradius
  end
"""

AMC = """:FULLY-SPECIFIED
:DEGREES
1
root 0 30 0 0 0 0
lhumerus 0 0 0
lradius 0
2
root 0 30 0 0 0 0
lhumerus 0 0 90
lradius 90
"""


def test_asf_amc_forward_kinematics_follows_the_acclaim_definition(tmp_path):
    (tmp_path / "07.asf").write_text(ASF)
    (tmp_path / "07_01.amc").write_text(AMC)
    assert find_asf(tmp_path / "07_01.amc") == tmp_path / "07.asf"
    skel = parse_asf(ASF)
    assert skel.bones["lradius"].dof == ("rx",) and skel.length_unit == 0.45
    frames, degrees = parse_amc(AMC)
    assert len(frames) == 2 and degrees is True
    from services.motion.asf_amc import asf_amc_kinematics

    names, parents, _, pos, _ = asf_amc_kinematics(skel, frames, True)
    i = names.index
    # frame 1: the humerus turned 90 degrees about z points along +x; the radius, whose local x axis
    # is the world's z (axis 0 0 90), bends by 90 degrees about it
    np.testing.assert_allclose(pos[0, i("lradius")], [0, 20, 0], atol=1e-9)
    np.testing.assert_allclose(pos[0, i("lradius_end")], [0, 15, 0], atol=1e-9)
    np.testing.assert_allclose(pos[1, i("lradius")], [10, 30, 0], atol=1e-9)
    assert parents[i("lradius")] == i("lhumerus")


def test_amc_without_its_skeleton_is_an_error(tmp_path):
    (tmp_path / "a.amc").write_text(AMC)
    (tmp_path / "x.asf").write_text(ASF)
    (tmp_path / "y.asf").write_text(ASF)
    with pytest.raises(ValueError, match="no ASF skeleton"):
        load_clip(tmp_path / "a.amc")


def test_cmu_asf_amc_and_bvh_of_the_same_take_agree(shared_data):
    cmu = shared_data / "mocap" / "cmu"
    amc = read_asf_amc(cmu / "01.asf", cmu / "01_01.amc")
    bvh = load_clip(cmu / "01_01.bvh")
    assert (amc.unit, amc.up_axis, amc.fps, amc.n_frames) == ("cmu", "+y", 120.0, bvh.n_frames)
    ja, jb = find_joints(amc), find_joints(bvh)
    frames = np.arange(0, amc.n_frames, 97)
    # the legs are the same skeleton in both files: same positions
    for name in ("l_knee", "r_ankle", "l_hip"):
        err = np.linalg.norm(amc.positions[frames, ja[name]] - bvh.positions[frames, jb[name]], axis=1)
        assert err.max() < 0.01, name
    # the BVH lacks the thorax bone, so the upper body sits lower; limb directions agree
    for a, b in (("l_shoulder", "l_elbow"), ("r_elbow", "r_wrist"), ("l_knee", "l_ankle")):
        da = amc.positions[frames, ja[b]] - amc.positions[frames, ja[a]]
        db = bvh.positions[frames, jb[b]] - bvh.positions[frames, jb[a]]
        cos = np.sum(da * db, axis=1) / np.linalg.norm(da, axis=1) / np.linalg.norm(db, axis=1)
        assert cos.min() > 0.995, (a, b)
