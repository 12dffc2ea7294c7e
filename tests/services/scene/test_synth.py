import json

import numpy as np
import pytest

from services.body.model import BodyModel, forward_kinematics
from services.io.sequence import load_sequence
from services.scene.synth import (
    STATION12_RECIPES,
    SynthOptions,
    plan_sequences,
    read_split,
    write_sequences,
)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    write_sequences(SynthOptions(preset="smoke", seed=3, seconds=0.5), out)
    return out / "smoke_000"


def test_smoke_sequence_is_valid_and_complete(smoke):
    seq = load_sequence(smoke)
    assert seq.n_frames == 10 and seq.rig.fps == 20.0 and seq.cameras == ["cam0", "cam1", "cam2"]
    assert seq.has_masks and seq.groundtruth is not None
    assert seq.read_frame("cam1", 0).shape == (480, 640, 3)
    assert (smoke / "frames" / "cam0" / "000000.jpg").is_file()
    assert not list(smoke.parent.glob(".*"))  # no temporary folders left


def test_ground_truth_joints_project_inside_the_true_person_mask_in_every_view(smoke):
    seq = load_sequence(smoke)
    for i in seq.indices:
        joints = seq.groundtruth.people(i)[0]
        for cam in seq.rig.cameras:
            mask = seq.read_mask(cam.name, i)
            uv = cam.project(joints)
            inside = cam.in_image(uv)
            assert inside.all(), (i, cam.name)
            cols, rows = np.round(uv).astype(int).T
            assert mask[rows, cols].all(), (i, cam.name, np.flatnonzero(~mask[rows, cols]))


def test_groundtruth_angles_reproduce_the_groundtruth_joints(smoke):
    doc = json.loads((smoke / "groundtruth_angles.json").read_text())
    gt = json.loads((smoke / "groundtruth.json").read_text())
    body = BodyModel(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc["people"][0]["body"].items()})
    for fa, fg in zip(doc["frames"], gt["frames"], strict=True):
        angles = np.array(fa["people"][0]["angles"])
        root = np.array(fa["people"][0]["root"])
        assert np.all(np.abs(angles) <= np.pi + 1e-9)
        np.testing.assert_allclose(forward_kinematics(angles, root, body)[0], fg["people"][0]["positions"], atol=1e-9)


def test_the_same_seed_gives_the_same_sequence(smoke, tmp_path):
    write_sequences(SynthOptions(preset="smoke", seed=3, seconds=0.5), tmp_path)
    again = tmp_path / "smoke_000"
    for name in ("groundtruth.json", "groundtruth_angles.json", "calibration.json"):
        assert (again / name).read_bytes() == (smoke / name).read_bytes(), name
    for cam in ("cam0", "cam1", "cam2"):
        for i in (0, 9):
            for name in (f"frames/{cam}/{i:06d}.jpg", f"masks/{cam}/{i:06d}.png"):
                diff = _difference(again / name, smoke / name)
                assert not diff, f"{name}: {diff}"
    other = tmp_path / "other"
    write_sequences(SynthOptions(preset="smoke", seed=4, seconds=0.5), other)
    assert (other / "smoke_000" / "groundtruth.json").read_bytes() != (smoke / "groundtruth.json").read_bytes()


def _difference(a, b) -> str:
    """ "" when the files are byte-identical, else how they differ: sizes and, decoded, how many pixels
    by how much (never the bytes: on CI pytest prints a failed comparison of two files in full)."""
    da, db = a.read_bytes(), b.read_bytes()
    if da == db:
        return ""
    import cv2

    x, y = (cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in (a, b))
    if x is None or y is None or x.shape != y.shape:
        return f"{len(da)} vs {len(db)} bytes, images {getattr(x, 'shape', None)} vs {getattr(y, 'shape', None)}"
    d = np.abs(x.astype(int) - y.astype(int))
    return f"{len(da)} vs {len(db)} bytes; {int((d > 0).sum())} pixel values differ, by at most {int(d.max())}"


def test_a_failure_leaves_nothing_half_written(tmp_path, monkeypatch):
    import services.scene.synth as synth

    def boom(*args, **kwargs):
        folder = args[1]
        (folder / "frames").mkdir(parents=True)
        raise RuntimeError("renderer died")

    monkeypatch.setattr(synth, "render_sequence", boom)
    with pytest.raises(RuntimeError, match="renderer died"):
        write_sequences(SynthOptions(preset="smoke", seconds=0.2), tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_options_are_checked():
    with pytest.raises(ValueError, match="unknown preset"):
        SynthOptions(preset="nope")
    with pytest.raises(ValueError, match="--seconds"):
        SynthOptions(seconds=0)
    with pytest.raises(ValueError, match="--people"):
        SynthOptions(people=0)


def test_station12_needs_motion_capture():
    with pytest.raises(ValueError, match="needs the motion-capture clips"):
        plan_sequences(SynthOptions(preset="station12", data_dir=None))


def test_station12_plan_uses_benchmark_clips_with_turns_and_gestures(shared_data):
    plans = plan_sequences(SynthOptions(preset="station12", seed=0, data_dir=shared_data))
    assert len(plans) == len(STATION12_RECIPES) == 12
    bench = {p.rsplit("/", 1)[-1] for p in read_split()["benchmark"]}
    full_turns = 0
    for plan in plans:
        assert 9.0 <= plan.n_frames / 20.0 <= 14.0
        assert set(plan.clips[0]) <= bench
        phi = plan.motions[0].angles[:, 0]
        full_turns += bool(np.ptp(phi) >= 2 * np.pi)
    assert full_turns >= 2
    # placed in the area, every ground-truth joint is seen by every camera
    from services.geometry.rigs import default_rig
    from services.scene.actor import pose_actor, random_actor
    from services.scene.synth import place_people

    rig = default_rig()
    for plan in plans:
        m = place_people(plan.motions, np.random.default_rng(plan.seed), plan.n_frames)[0]
        assert np.linalg.norm(m.pelvis[:, :2], axis=1).max() < 1.8, plan.name
        actor = random_actor(1, detail="low")
        joints = pose_actor(actor.shape, m, mesh=actor.mesh).joints.reshape(-1, 3)
        for cam in rig.cameras:
            assert cam.in_image(cam.project(joints)).all(), (plan.name, cam.name)
    # reproducible from the seed
    again = plan_sequences(SynthOptions(preset="station12", seed=0, data_dir=shared_data))
    np.testing.assert_array_equal(again[5].motions[0].angles, plans[5].motions[0].angles)


def test_train_plan_uses_every_training_clip_once(shared_data):
    plans = plan_sequences(SynthOptions(preset="train", seed=0, data_dir=shared_data, seconds=2.0))
    used = [c for p in plans for c in p.clips[0]]
    train = [p.rsplit("/", 1)[-1] for p in read_split()["train"]]
    assert sorted(used) == sorted(train)
    assert all(p.n_frames <= 40 for p in plans)


# -- capture scenes -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def capture_scene(tmp_path_factory):
    from tests.services.motion.samples import CAPTURE_FRAMES, simple_bvh

    root = tmp_path_factory.mktemp("capture")
    (root / "mocap").mkdir()
    (root / "mocap" / "shrug.bvh").write_text(simple_bvh(CAPTURE_FRAMES, frame_time=0.05))
    options = SynthOptions(preset="station12", seed=5, mocap_dir=root / "mocap")
    write_sequences(options, root / "a")
    return root, options


def _yaw_fit(a, b):
    """The largest distance left once the best turn about the vertical and shift take ``a`` onto ``b`` ((N, 3))."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    p, q = a - ca, b - cb
    yaw = np.arctan2(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]), np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.linalg.norm(p @ R.T - q, axis=1).max()


def test_a_capture_scenes_ground_truth_is_the_captured_skeleton(capture_scene):
    from services.io.sequence import read_true_poses
    from services.scene.actor import ActorShape
    from tests.services.motion.samples import expected_capture_joints

    root, _ = capture_scene
    seq = root / "a" / "shrug"
    meta = json.loads((seq / "synth.json").read_text())
    assert meta["kind"] == "capture" and meta["shadows"] == "cast" and meta["people"][0]["skeleton"] == "capture"
    shape = ActorShape(**meta["people"][0]["actor"]["shape"])
    gt = load_sequence(seq).groundtruth
    got = np.stack([gt.people(i)[0] for i in range(10)])
    # the hand-worked joints, placed by one turn about the vertical and one shift
    assert _yaw_fit(expected_capture_joints(shape).reshape(-1, 3), got.reshape(-1, 3)) < 1e-6
    # the angles are the model's closest poses, with their errors
    doc = json.loads((seq / "groundtruth_angles.json").read_text())
    assert "approximation" in doc["about"]
    body = BodyModel(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc["people"][0]["body"].items()})
    errors = []
    for fa in doc["frames"]:
        p = fa["people"][0]
        model = forward_kinematics(np.array(p["angles"]), np.array(p["root"]), body)[0]
        err = np.linalg.norm(model - got[fa["index"]], axis=1).mean()
        assert p["fit_error_m"] == pytest.approx(err, abs=1e-9)
        errors.append(err)
    assert max(errors[:6]) < 1e-4 and errors[7] > 0.005  # the shrug is beyond the model
    assert doc["people"][0]["fit_error_cm"]["max"] == pytest.approx(100 * max(errors), abs=1e-3)
    assert meta["people"][0]["fit_error_cm"] == doc["people"][0]["fit_error_cm"]
    assert read_true_poses(seq).people(7)[0][0].shape == (13,)


def test_the_same_seed_gives_the_same_capture_scene(capture_scene, tmp_path):
    root, options = capture_scene
    write_sequences(options, tmp_path)
    a, b = root / "a" / "shrug", tmp_path / "shrug"
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "synth.json")
    assert len(files) > 60
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_the_model_kind_is_still_there_and_smoke_cannot_be_captured(tmp_path):
    assert SynthOptions(preset="station12").scene_kind == "capture"
    assert SynthOptions(preset="smoke").scene_kind == "model"
    assert SynthOptions(preset="smoke", mocap_dir=tmp_path).scene_kind == "capture"
    assert SynthOptions(preset="train", kind="model").scene_kind == "model"
    with pytest.raises(ValueError, match="--kind capture needs motion capture"):
        SynthOptions(preset="smoke", kind="capture")
    with pytest.raises(ValueError, match="--kind must be one of capture, model"):
        SynthOptions(preset="train", kind="honest")


def test_crossing_walkers_pass_between_a_camera_and_the_person_and_keep_clear():
    from services.geometry.rigs import default_rig
    from services.scene.synth import CROSSING_CLEARANCE, CROSSINGS, crossing_walkers

    rig = default_rig()
    n = 60
    person = np.stack([np.linspace(-0.5, 0.5, n), np.zeros(n)], axis=1)
    walkers = crossing_walkers(np.random.default_rng(3), rig, [person], 20.0, 11, 5.8, 3)
    assert len(walkers) == 3
    for _, pose, c in walkers:
        xy = pose.transforms[:, 0, :2, 3]
        cam = rig.cameras[c.camera].center[:2]
        target = person[c.frame]
        # on the line of sight at the frame, the drawn fraction of the way from the camera
        np.testing.assert_allclose(xy[c.frame], cam + c.fraction * (target - cam), atol=1e-9)
        assert CROSSINGS[0] <= c.fraction <= CROSSINGS[1]
        assert np.linalg.norm(xy[:n] - person, axis=1).min() >= CROSSING_CLEARANCE
        # in the scene only inside the ring, and there at the crossing
        assert c.visible[c.frame] and not c.visible[np.linalg.norm(xy, axis=1) >= 5.8].any()
        # walking across the line of sight, not along it
        step = xy[c.frame + 1] - xy[c.frame - 1]
        sight = (target - cam) / np.linalg.norm(target - cam)
        assert abs(np.dot(step / np.linalg.norm(step), sight)) < np.sin(np.deg2rad(25.0))
