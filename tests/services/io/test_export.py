import json

import numpy as np
import pytest

from services.body.model import DEFAULT_BODY, DEFAULT_LIMITS, JOINT_NAMES, POSE_NAMES, forward_kinematics
from services.cli import main
from services.io.bvh import fit_body, read_result_bvh, write_result_bvh
from services.io.trc import parse_trc, write_result_trc
from services.motion.bvh import parse_bvh


def result_doc(rng, n=12, people=(0,), body=DEFAULT_BODY, gaps=(), fps=20.0):
    """A result document whose answers are the body's forward kinematics of random poses in the limits."""
    frames = []
    for i in range(n):
        ps = []
        for pid in people:
            if (i, pid) in gaps:
                ps.append({"id": pid, "joints": None, "angles": None, "root": [0.0, 0.0, 1.2], "smoothed": None})
                continue
            pose = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1])
            root = rng.normal([pid, 0.0, 1.2], 0.3)
            joints = forward_kinematics(pose, root, body)[0]
            ps.append(
                {
                    "id": pid,
                    "joints": {j: list(map(float, row)) for j, row in zip(JOINT_NAMES, joints, strict=True)},
                    "angles": {a: float(v) for a, v in zip(POSE_NAMES, pose, strict=True)},
                    "root": list(map(float, root)),
                    "smoothed": {
                        "joints": {j: list(map(float, row + 0.01)) for j, row in zip(JOINT_NAMES, joints, strict=True)}
                    },
                }
            )
        frames.append({"index": 10 + i, "people": ps})
    return {"version": 1, "sequence": {"fps": fps, "frames": n}, "frames": frames}


def joints_of(doc, pid, key=None):
    out = np.full((len(doc["frames"]), 8, 3), np.nan)
    for k, f in enumerate(doc["frames"]):
        for p in f["people"]:
            src = p if key is None else p[key]
            if p["id"] == pid and src and src["joints"]:
                out[k] = [src["joints"][j] for j in JOINT_NAMES]
    return out


def test_trc_is_read_back_by_our_reader_in_the_world_frame(rng):
    doc = result_doc(rng, gaps={(3, 0)})
    data = parse_trc(write_result_trc(doc), z_up=True)
    assert data.markers == JOINT_NAMES and data.units == "m" and data.data_rate == 20.0
    assert data.frames.tolist() == list(range(10, 22))
    np.testing.assert_allclose(data.times, np.arange(10, 22) / 20.0, atol=1e-6)
    np.testing.assert_allclose(data.points, joints_of(doc, 0), atol=1e-6)  # NaN for the gap
    assert np.isnan(data.points[3]).all()


def test_trc_is_y_up_as_pose2sim_writes_it(rng):
    doc = result_doc(rng, n=2)
    raw = parse_trc(write_result_trc(doc)).points
    np.testing.assert_allclose(raw[..., 1], joints_of(doc, 0)[..., 2], atol=1e-6)  # file Y is world z


def test_trc_names_each_persons_markers_and_can_hold_smoothed_answers(rng):
    doc = result_doc(rng, n=3, people=(0, 2))
    data = parse_trc(write_result_trc(doc, smoothed=True), z_up=True)
    assert data.markers[:2] == ("p0_torso", "p0_head") and data.markers[8] == "p2_torso" and len(data.markers) == 16
    np.testing.assert_allclose(data.points[:, 8:], joints_of(doc, 2, "smoothed"), atol=1e-6)


@pytest.mark.parametrize("scale", [1.0, 1.12])
def test_bvh_round_trips_to_the_same_joints_within_1_mm(rng, scale):
    body = DEFAULT_BODY.scaled(scale)
    doc = result_doc(rng, body=body)
    joints, fps = read_result_bvh(write_result_bvh(doc))
    assert fps == pytest.approx(20.0) and joints.shape == (12, 8, 3)
    assert np.linalg.norm(joints - joints_of(doc, 0), axis=-1).max() < 1e-3


def test_bvh_hierarchy_and_the_fitted_body(rng):
    body = DEFAULT_BODY.scaled(0.9)
    doc = result_doc(rng, n=5, body=body)
    bvh = parse_bvh(write_result_bvh(doc))
    assert bvh.joint_names == (
        "torso", "neck", "neck_end", "l_shoulder", "l_elbow", "l_elbow_end", "r_shoulder", "r_elbow", "r_elbow_end",
    )  # fmt: skip
    assert bvh.channels[0][:3] == ("Xposition", "Yposition", "Zposition") and bvh.motion.shape == (5, 6 + 5 * 3)
    np.testing.assert_allclose(bvh.offsets[4], [0.0, -body.upper_arm_length, 0.0], atol=1e-6)  # y up
    fitted = fit_body(
        np.array([[p["angles"][a] for a in POSE_NAMES] for f in doc["frames"] for p in f["people"]]),
        np.array([p["root"] for f in doc["frames"] for p in f["people"]]),
        joints_of(doc, 0),
    )
    assert fitted.neck_base == pytest.approx(body.neck_base) and fitted.shoulder_offset == pytest.approx(
        body.shoulder_offset
    )


def test_bvh_frames_without_an_answer_hold_the_nearest_earlier_pose(rng):
    doc = result_doc(rng, n=6, people=(0, 1), gaps={(0, 1), (1, 1), (4, 1)})
    joints, _ = read_result_bvh(write_result_bvh(doc, person=1))
    truth = joints_of(doc, 1)
    for k, src in enumerate([2, 2, 2, 3, 3, 5]):
        assert np.abs(joints[k] - truth[src]).max() < 1e-3


def test_bvh_refuses_what_it_cannot_hold(rng):
    doc = result_doc(rng, n=3)
    with pytest.raises(ValueError, match="no pose for person 4; it has poses for \\[0\\]"):
        write_result_bvh(doc, person=4)
    doc["frames"][1]["people"][0]["joints"]["l_wrist"][2] += 0.05
    with pytest.raises(ValueError, match="not one body's forward kinematics"):
        write_result_bvh(doc)
    no_poses = {"sequence": {"fps": 20}, "frames": [{"index": 0, "people": [{"id": 0, "joints": None}]}]}
    with pytest.raises(ValueError, match="holds no poses"):
        write_result_trc(no_poses)


def test_export_cli_writes_both_formats_and_refuses_bad_input(rng, tmp_path, capsys):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result_doc(rng, n=4)))
    assert main(["export", str(path), "--format", "trc", "--out", str(tmp_path / "a.trc")]) == 0
    assert parse_trc((tmp_path / "a.trc").read_text()).points.shape == (4, 8, 3)
    assert main(["export", str(path), "--format", "bvh", "--out", str(tmp_path / "a.bvh")]) == 0
    assert "BVH written to" in capsys.readouterr().out
    (tmp_path / "bad.json").write_text("[1, 2]")
    assert main(["export", str(tmp_path / "bad.json"), "--format", "trc", "--out", str(tmp_path / "b.trc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a result document" in err
    assert main(["export", str(tmp_path / "none.json"), "--format", "bvh", "--out", str(tmp_path / "b.bvh")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "b.trc").exists() and not (tmp_path / "b.bvh").exists()


def test_overlay_video_draws_the_answers_on_every_view(tmp_path):
    import cv2

    from services.io.overlay import write_overlay_video
    from services.io.sequence import open_sequence
    from tests.helpers.scenes import write_scene

    scene = write_scene(tmp_path / "scene", n_frames=3, seed=4)
    with open_sequence(scene) as seq:
        cams = list(seq.cameras)
    pose = np.zeros(13)
    frames = [
        {"index": i, "people": [{"id": 0, "angles": dict(zip(POSE_NAMES, pose, strict=True)), "root": [0, 0, 1.2]}]}
        for i in range(3)
    ]
    doc = {"sequence": {"cameras": cams, "fps": 20}, "frames": frames}
    out = tmp_path / "overlay.mp4"
    assert write_overlay_video(doc, scene, out, scale=0.5) == 3
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    ok, img = cap.read()
    cap.release()
    assert ok and img.shape[1] > img.shape[0]  # the views side by side
    with pytest.raises(ValueError, match="the result is for cameras"):
        write_overlay_video({**doc, "sequence": {"cameras": ["x"]}}, scene, tmp_path / "bad.mp4")
    assert not (tmp_path / "bad.mp4").exists()
