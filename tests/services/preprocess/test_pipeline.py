"""Pre-processing of rendered scenes with known answers (see scenes.py)."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from services.preprocess import PreprocessConfig, Preprocessor, chunk_bounds, preprocess_chunk
from tests.conftest import REPO
from tests.services.preprocess.scenes import Walker, make_scene

RED = (40, 60, 170)
GREEN = (30, 150, 60)
CONFIG = PreprocessConfig(chunk_frames=4, warmup_frames=2)


def _run(scene, config=CONFIG, backgrounds=True):
    idx = list(range(scene.n_frames))
    out = []
    for chunk in chunk_bounds(idx, config):
        out += preprocess_chunk(
            scene.read_frame, scene.rig, chunk, idx, config, scene.backgrounds if backgrounds else None
        )
    return out


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.fixture(scope="module")
def one_person():
    return make_scene([Walker((-0.9, -0.6, 1.2), (0.3, 0.4, 1.2), RED)], 8, seed=5)


@pytest.fixture(scope="module")
def one_person_result(one_person):
    return _run(one_person)


def test_one_person_is_found_at_its_torso_in_every_frame(one_person, one_person_result):
    assert [r.index for r in one_person_result] == list(range(8))
    for r in one_person_result:
        assert len(r.people) == 1
        p = r.people[0]
        truth = one_person.roots[r.index][0]
        assert p.id == 0
        assert np.linalg.norm(p.position - truth) < 0.12, (r.index, p.position, truth)
        assert np.linalg.norm(p.position[:2] - truth[:2]) < 0.06
        # legs reach the floor, the head is at 1.2 + 0.535 m
        assert p.lower[2] < 0.1 and 1.65 < p.height_m < 1.85
        assert r.cameras_used == ("cam0", "cam1", "cam2")
        assert {"background", "carve", "people", "update", "views", "total", "total_cpu"} <= set(r.timings_ms)
    assert "warmup" in one_person_result[0].timings_ms and "warmup" in one_person_result[4].timings_ms
    assert "warmup" not in one_person_result[1].timings_ms


def test_masks_rois_and_edges_of_one_person(one_person, one_person_result):
    for r in one_person_result:
        views = r.views_of(0)
        assert [v.camera for v in views] == ["cam0", "cam1", "cam2"]
        for cam, v in zip(one_person.rig.cameras, views, strict=True):
            truth = one_person.masks[cam.name][r.index]
            improved = r.improved_mask(cam.name, truth.shape)
            assert r.foreground[cam.name].shape == truth.shape
            assert _iou(r.foreground[cam.name], truth) > 0.8
            assert _iou(improved, truth) > 0.75, (r.index, cam.name)
            u0, v0, w, h = v.bbox
            roi = np.zeros_like(truth)
            roi[v0 : v0 + h, u0 : u0 + w] = True
            assert (truth & roi).sum() > 0.97 * truth.sum()
            assert w * h < 2.5 * (np.ptp(np.nonzero(truth)[1]) + 1) * (np.ptp(np.nonzero(truth)[0]) + 1)
            assert v.visible and 0.4 < v.scale < 1.2
            # edges lie on or near the true outline
            assert v.edges.sum() > 100
            ys, xs = np.nonzero(v.edges)
            near = np.zeros_like(truth)
            near[v0 : v0 + h, u0 : u0 + w] = True
            import cv2

            band = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
            assert band[ys + v0, xs + u0].mean() > 0.9


def test_two_people_with_clutter_and_a_light_change():
    scene = make_scene(
        [
            Walker((-1.0, 0.5, 1.2), (-0.2, 1.0, 1.2), RED),
            Walker((0.6, -0.9, 1.15), (1.1, 0.0, 1.15), GREEN, legs=False),
        ],
        8,
        seed=6,
        distractor_camera="cam1",
        floor_box=True,
        brightness={4: 1.25},
    )
    results = _run(scene)
    for r in results:
        assert len(r.people) == 2, (r.index, [p.position for p in r.people])
        a, b = r.people
        assert (a.id, b.id) == (0, 1) and a.position[0] < b.position[0]
        red, green = scene.roots[r.index]
        assert np.linalg.norm(a.position - red) < 0.12 and np.linalg.norm(b.position - green) < 0.12
        assert len(r.views) == 6 and [v.person for v in r.views] == [0, 0, 0, 1, 1, 1]
        # the disc moving in cam1 and the box on the floor are in the raw mask, not in the improved one
        truth = scene.masks["cam1"][r.index]
        assert _iou(r.improved_mask("cam1", truth.shape), truth) > _iou(r.foreground["cam1"], truth) + 0.05


def test_a_camera_with_an_empty_mask_is_left_out_and_its_mask_comes_from_the_others():
    scene = make_scene([Walker((-0.5, -0.3, 1.2), (0.5, 0.3, 1.2), RED)], 8, seed=7, blind={"cam2": (4, 7)})
    results = _run(scene)
    for r in results:
        assert len(r.people) == 1
        truth_root = scene.roots[r.index][0]
        assert np.linalg.norm(r.people[0].position - truth_root) < 0.15
        truth = scene.masks["cam2"][r.index]
        if r.index >= 4:
            assert r.cameras_used == ("cam0", "cam1")
            assert r.foreground["cam2"].sum() < 200
            # the voxels carved by cam0 and cam1, projected into cam2, cover its person
            improved = r.improved_mask("cam2", truth.shape)
            assert (improved & truth).sum() > 0.9 * truth.sum() and _iou(improved, truth) > 0.5
        else:
            assert r.cameras_used == ("cam0", "cam1", "cam2")


def test_a_person_partly_outside_one_view():
    # 2.3 m in front of cam1: its legs below the image, the upper body inside
    scene = make_scene([Walker((1.6, 0.3, 1.2), (1.7, 0.0, 1.2), RED)], 6, seed=8)
    results = _run(scene, PreprocessConfig(chunk_frames=6, warmup_frames=0))
    cam1 = scene.rig["cam1"]
    for r in results:
        assert len(r.people) == 1
        p = r.people[0]
        assert np.linalg.norm(p.position[:2] - scene.roots[r.index][0][:2]) < 0.1
        v = r.views_of(0)[1]
        assert v.camera == "cam1"
        _, v0, _, h = v.bbox
        assert v0 + h == cam1.height  # clipped at the bottom of the image
        assert all(x.visible for x in r.views_of(0)[::2])
        truth = scene.masks["cam1"][r.index]
        assert _iou(r.improved_mask("cam1", truth.shape), truth) > 0.6


def test_chunks_give_the_same_results_whatever_runs_them(one_person, one_person_result):
    idx = list(range(one_person.n_frames))
    # the second chunk alone, computed first, in a fresh call
    second = preprocess_chunk(one_person.read_frame, one_person.rig, idx[4:], idx, CONFIG, one_person.backgrounds)
    seq = Preprocessor(one_person.read_frame, one_person.rig, idx, CONFIG, one_person.backgrounds)
    sequential = [seq.process(i) for i in idx]
    for a, b, c in zip(one_person_result, sequential, [None] * 4 + second, strict=True):
        for other in [b] + ([c] if c is not None else []):
            assert a.index == other.index and len(a.people) == len(other.people)
            for pa, pb in zip(a.people, other.people, strict=True):
                np.testing.assert_array_equal(pa.position, pb.position)
                assert pa.n_voxels == pb.n_voxels
            for va, vb in zip(a.views, other.views, strict=True):
                assert va.bbox == vb.bbox and va.scale == vb.scale
                np.testing.assert_array_equal(va.mask, vb.mask)
                np.testing.assert_array_equal(va.edges, vb.edges)
            for cam in one_person.rig.names:
                np.testing.assert_array_equal(a.foreground[cam], other.foreground[cam])
    with pytest.raises(ValueError, match="must follow the previous frame"):
        Preprocessor(one_person.read_frame, one_person.rig, idx, CONFIG, one_person.backgrounds).process(2)


def test_without_background_frames_the_median_seed_finds_a_walking_person(one_person):
    results = _run(one_person, PreprocessConfig(chunk_frames=8, warmup_frames=0), backgrounds=False)
    found = [
        len(r.people) == 1 and np.linalg.norm(r.people[0].position - one_person.roots[r.index][0]) < 0.15
        for r in results
    ]
    assert sum(found) >= 7


def test_inputs_are_checked(one_person):
    idx = list(range(one_person.n_frames))
    rf, rig = one_person.read_frame, one_person.rig
    with pytest.raises(ValueError, match="contiguous run of all_indices"):
        preprocess_chunk(rf, rig, [0, 2], idx, CONFIG)
    with pytest.raises(ValueError, match="not in all_indices"):
        preprocess_chunk(rf, rig, [20], idx, CONFIG)
    with pytest.raises(ValueError, match="strictly increasing"):
        preprocess_chunk(rf, rig, [0], [0, 0, 1], CONFIG)
    with pytest.raises(ValueError, match="backgrounds for unknown camera"):
        preprocess_chunk(rf, rig, [0], idx, CONFIG, {"cam9": []})
    from services.geometry.camera import Rig

    with pytest.raises(ValueError, match="carving needs carve_min_votes = 2"):
        preprocess_chunk(rf, Rig(rig.cameras[:1]), [0], idx, CONFIG)
    with pytest.raises(ValueError, match="is 320x240 but the camera is 640x480"):
        preprocess_chunk(lambda c, i: np.zeros((240, 320, 3), np.uint8), rig, [0], idx, CONFIG)
    assert preprocess_chunk(rf, rig, [], idx, CONFIG) == []
    assert chunk_bounds(range(10), PreprocessConfig(chunk_frames=4)) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]


def test_an_empty_scene_has_no_people():
    scene = make_scene([], 5, seed=9, distractor_camera="cam0", floor_box=True)
    results = _run(scene)
    assert all(len(r.people) == 0 and r.views == () for r in results)


def test_preprocess_does_no_io_and_imports_no_service_layer():
    code = (
        "import sys, services.preprocess, services.preprocess.pipeline; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('sqlalchemy', 'celery', 'fastapi', 'redis', 'workers', 'api') or m.startswith('services.io') "
        "or m.startswith('services.persistence') or m == 'services.settings'); print(','.join(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert done.stdout.strip() == ""


class _Store:
    """An in-memory store as :func:`services.preprocess.pipeline.use_store` takes one (the workers' is a folder)."""

    def __init__(self):
        self.kept = {}
        self.made = []

    def get_or_make(self, kind, key, make):
        if (kind, key) not in self.kept:
            self.made.append(kind)
            self.kept[kind, key] = {k: np.array(v) for k, v in make().items()}  # copies, as a file would give
        return self.kept[kind, key]


@pytest.fixture
def store():
    from services.preprocess import pipeline

    s = _Store()
    previous = pipeline.use_store(s)
    pipeline._LOOKUPS.clear()
    pipeline._ESTIMATES.clear()
    yield s
    pipeline.use_store(previous)
    pipeline._LOOKUPS.clear()
    pipeline._ESTIMATES.clear()


def test_a_process_that_loads_the_lookup_and_empty_scene_gives_the_same_results(one_person, store):
    """What another process made and kept is loaded (a new process: memos empty), and the results are the ones
    made here without a store; a change of the grid or the configuration is not found."""
    from services.preprocess import pipeline

    config = PreprocessConfig(chunk_frames=4, warmup_frames=2, seed_median_frames=5)
    idx = list(range(one_person.n_frames))
    pipeline.use_store(None)
    made = _run(one_person, config, backgrounds=False)
    lookup = pipeline.lookup_for(one_person.rig, config)
    pipeline.use_store(store)
    pipeline._LOOKUPS.clear()
    pipeline._ESTIMATES.clear()
    pipeline.prepare(one_person.read_frame, one_person.rig, idx, config)  # the process that makes them
    assert store.made == ["lookup", "empty_scene"]
    pipeline._LOOKUPS.clear()
    pipeline._ESTIMATES.clear()
    loaded = _run(one_person, config, backgrounds=False)  # another process, which loads them
    assert store.made == ["lookup", "empty_scene"]
    again = pipeline.lookup_for(one_person.rig, config)
    assert again is not lookup
    for name in ("pixel", "offsets", "seen", "block_rects", "block_seen"):
        np.testing.assert_array_equal(getattr(again, name), getattr(lookup, name))
        assert not getattr(again, name).flags.writeable
    assert again.shapes == lookup.shapes and again.cameras == lookup.cameras and again.block == lookup.block
    np.testing.assert_array_equal(again.grid.origin, lookup.grid.origin)
    assert (again.grid.shape, again.grid.voxel_size) == (lookup.grid.shape, lookup.grid.voxel_size)
    for a, b in zip(made, loaded, strict=True):
        assert len(a.people) == len(b.people) and len(a.people) > 0
        for pa, pb in zip(a.people, b.people, strict=True):
            np.testing.assert_array_equal(pa.position, pb.position)
        for cam in one_person.rig.names:
            np.testing.assert_array_equal(a.foreground[cam], b.foreground[cam])
    # another chunk size finds the same estimate; another seed parameter or grid does not
    pipeline._ESTIMATES.clear()
    pipeline.prepare(one_person.read_frame, one_person.rig, idx, replace(config, chunk_frames=3))
    assert store.made == ["lookup", "empty_scene"]
    pipeline.prepare(one_person.read_frame, one_person.rig, idx, replace(config, seed_median_frames=4))
    assert store.made == ["lookup", "empty_scene", "empty_scene"]
    pipeline.prepare(one_person.read_frame, one_person.rig, idx, replace(config, voxel_size_m=0.06))
    assert store.made == ["lookup", "empty_scene", "empty_scene", "lookup", "empty_scene"]


def test_a_stored_entry_that_does_not_fit_is_made_again(one_person, store):
    from services.preprocess import pipeline
    from services.preprocess.grid import lookup_from_arrays

    config = PreprocessConfig(chunk_frames=4, warmup_frames=2, seed_median_frames=5)
    made = pipeline.lookup_for(one_person.rig, config)
    for key in list(store.kept):
        store.kept[key] = {**store.kept[key], "seen": store.kept[key]["seen"][:-1]}
    pipeline._LOOKUPS.clear()
    again = pipeline.lookup_for(one_person.rig, config)
    np.testing.assert_array_equal(again.seen, made.seen)
    with pytest.raises(ValueError, match="seen must be uint16"):
        lookup_from_arrays(next(iter(store.kept.values())))
    with pytest.raises(ValueError, match="needs the array 'pixel'"):
        lookup_from_arrays({k: v for k, v in next(iter(store.kept.values())).items() if k != "pixel"})
