"""Tree thresholds trained on scenes: samples from real pre-processed views, the fit, the held-out check, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.body.model import forward_kinematics
from services.hypotheses import load_library
from services.hypotheses.build import node_parents
from services.hypotheses.training import level_distances, pose_index, thresholds_from, validate
from services.io.sequence import read_true_poses
from services.pipeline.config import PipelineConfig
from services.pipeline.thresholds import (
    SceneSamples,
    collect_scene_samples,
    fit_scene_thresholds,
    refitted_header,
    split_sequences,
)
from tests.helpers.scenes import write_scene

FRAMES = 8


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("thr")
    return [write_scene(root / f"seq_{k}", n_frames=FRAMES, seed=k, angles=True) for k in range(2)]


@pytest.fixture(scope="module")
def collected(scenes: list[Path], tiny_library_path: Path) -> SceneSamples:
    lib = load_library(tiny_library_path)
    out = SceneSamples()
    for s in scenes:
        collect_scene_samples(s, lib, PipelineConfig(), pose_index(lib.grid), out, stride=2)
    return out


def test_samples_come_from_every_matched_view_with_the_true_exemplar(
    collected: SceneSamples, scenes: list[Path], tiny_library_path: Path
) -> None:
    lib = load_library(tiny_library_path)
    assert collected.frames == 2 * (FRAMES // 2)  # every 2nd frame of each sequence sampled
    assert collected.true_person_frames == collected.frames  # one person in each
    # the background is estimated from 8 frames only, so not every person-frame is found
    assert 0 < collected.matched_person_frames <= collected.true_person_frames
    assert all(collected.samples[s.name] for s in scenes)
    assert collected.views == sum(len(v) for v in collected.samples.values()) > 0
    # the true leaf is the exemplar of the grid pose nearest by the 24-vector of joints (brute force over the grid)
    grid_joints = forward_kinematics(lib.grid.poses(np.arange(lib.grid.n_poses))).reshape(-1, 24)
    truth = read_true_poses(scenes[0])
    assert truth is not None
    for s in collected.samples[scenes[0].name]:
        nearest = int(np.argmin(np.linalg.norm(grid_joints - forward_kinematics(s.pose).reshape(1, 24), axis=1)))
        assert s.true_leaf == int(lib.sets[s.canvas.elevation_set].pose_exemplar[nearest])
        # the view-relative heading plus the viewer's azimuth is a true world heading of the scene
        world = (s.pose[0] + s.canvas.azimuth + math.pi) % (2 * math.pi) - math.pi
        headings = [a[0] for people in truth.poses.values() for a, _ in people.values()]
        assert min(abs((world - h + math.pi) % (2 * math.pi) - math.pi) for h in headings) < 1e-9
        # the true torso centre lands inside the canvas's search window
        rel = np.abs(s.true_xy - np.asarray(s.canvas.centre, float))
        assert np.all(rel <= np.asarray(s.canvas.radius) + lib.params.level_steps_px[0])


def test_thresholds_are_the_survival_quantile_and_held_out_is_measured_before_and_after(
    collected: SceneSamples, tiny_library_path: Path
) -> None:
    lib = load_library(tiny_library_path)
    fit_names, held_names = split_sequences(list(collected.samples), 2)
    assert (fit_names, held_names) == (["seq_0"], ["seq_1"])
    fit, held = collected.samples["seq_0"], collected.samples["seq_1"]
    new, stats = fit_scene_thresholds(lib, fit, held, min_views=1)
    _, kept = fit_scene_thresholds(lib, fit, held, min_views=len(fit) + 1)
    assert kept[0]["thresholds_px"] == [float(t) for t in lib.sets[0].thresholds]
    assert "kept_previous" in kept[0]["training"]
    eset = lib.sets[0]
    dist = level_distances(lib, eset, node_parents(eset), fit)
    expected = thresholds_from(dist, lib.params.threshold_quantile, lib.params.threshold_margin)
    np.testing.assert_allclose(new.sets[0].thresholds, expected)
    assert stats[0]["thresholds_px"] == [float(t) for t in expected]
    assert stats[0]["previous_thresholds_px"] == [float(t) for t in eset.thresholds]
    assert stats[0]["training"]["n"] == len(fit)
    index = pose_index(lib.grid)
    assert stats[0]["validation"]["before"] == validate(lib, eset, held, 300, index)
    assert stats[0]["validation"]["after"] == validate(new, new.sets[0], held, 300, index)
    header = refitted_header({"elevation_sets": [{"thresholds_px": [1, 2, 3, 4], "training": {"n": 5}}]}, stats, {})
    assert header["elevation_sets"][0]["thresholds_px"] == stats[0]["thresholds_px"]
    assert header["elevation_sets"][0]["training_renders"] == {"n": 5}


def test_split_sequences() -> None:
    assert split_sequences(["d", "a", "c", "b"], 2) == (["a", "c"], ["b", "d"])
    assert split_sequences(["b", "a"], 0) == (["a", "b"], [])
    with pytest.raises(ValueError, match="hold_out_every"):
        split_sequences(["a"], 1)


def test_cli_writes_a_retrained_copy(
    scenes: list[Path], tiny_library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.cli import main

    out = tmp_path / "scenes.ptlib"
    data = scenes[0].parent
    args = ["fit", "thresholds", "--library", str(tiny_library_path), "--data", str(data), "--out", str(out)]
    opts = ["--stride", "2", "--hold-out-every", "2", "--min-views", "1", "--allow-unlabelled", "--no-progress"]
    rc = main([*args, *opts])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "held out" in printed and "->" in printed
    old, new = load_library(tiny_library_path), load_library(out, verify=True)
    # other thresholds make another library: a job pinned to the old one's hash refuses the new one
    assert new.content_hash != old.content_hash and new.params == old.params
    assert f"library {new.id}" in printed
    header = json.loads((out / "header.json").read_text())
    assert header["thresholds"]["fit_sequences"] == ["seq_0"]
    assert header["thresholds"]["held_out_sequences"] == ["seq_1"]
    assert list(new.sets[0].thresholds) == header["elevation_sets"][0]["thresholds_px"]
    assert header["elevation_sets"][0]["training"]["source"] == "scenes"
    # the library is copied, never changed in place
    assert main([*args[:-1], str(tiny_library_path), "--allow-unlabelled", "--no-progress"]) == 2
    assert "--out must differ" in capsys.readouterr().err
