import json
import os
import subprocess
import sys

import numpy as np
import pytest

from services.bench.table import (
    SequenceCurves,
    error_curve,
    figure5,
    resolve_configs,
    table_markdown,
    table_rows,
    torso_turns,
)
from services.cli import main
from services.jobs.configure import resolve_config
from services.pipeline.evaluate import error_statistics
from tests.helpers.scenes import write_scene

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def result(config, sequence, errors, missed=0, false=0, seconds=0.5, job=1):
    """A result document with one person per frame and the given errors (None: no answer)."""
    frames = [
        {"index": i, "people": [] if e is None else [{"id": 0, "error_cm": e, "smoothed": {"error_cm": e - 1}}]}
        for i, e in enumerate(errors)
    ]
    answered = sum(e is not None for e in errors)
    return {
        "config": {"name": config, "library": "/lib", "library_hash": "abc"},
        "sequence": {"id": 1, "name": sequence, "fps": 20.0},
        "job": {
            "id": job,
            "timings": {"detect_task_seconds": 0.4 * len(errors), "trajectory_seconds": 0.1 * len(errors)},
        },
        "summary": {
            "frames": len(errors),
            "seconds_per_triplet": seconds,
            "person_frames_truth": answered + missed,
            "answered": answered,
            "missed": missed,
            "false_answers": false,
        },
        "frames": frames,
    }


def test_rows_pool_sequences_and_report_what_is_not_available():
    results = [
        result("s-det", "b", [10.0, 20.0, None], missed=1, seconds=1.0, job=2),
        result("s-det", "a", [5.0, 15.0], false=1, seconds=0.5, job=1),
        result("single", "a", [30.0, 8.0], job=3),
    ]
    rows = table_rows(
        results,
        ["single", "s-det", "papf"],
        unavailable={"papf": "configuration 'papf' needs the particle filter"},
        failed=[{"config": "single", "sequence": "b", "error": "frames 0-2: unreadable"}],
        sequences=["a", "b"],
    )
    by = {(r["config"], r["sequence"]): r for r in rows}
    assert [(r["config"], r["sequence"]) for r in rows] == [
        (c, s) for c in ("single", "s-det", "papf") for s in ("a", "b", "all")
    ]
    pooled = by[("s-det", "all")]
    expected = error_statistics([10.0, 20.0, 5.0, 15.0])
    assert pooled["mean_cm"] == pytest.approx(expected["mean"]) and pooled["std_cm"] == pytest.approx(expected["std"])
    assert pooled["median_cm"] == pytest.approx(12.5) and pooled["under_10cm"] == pytest.approx(0.25)
    assert pooled["smoothed_mean_cm"] == pytest.approx(11.5)
    assert (pooled["person_frames_truth"], pooled["answered"], pooled["missed"], pooled["false_answers"]) == (
        5,
        4,
        1,
        1,
    )
    assert pooled["miss_rate"] == pytest.approx(0.2)
    assert pooled["seconds_per_triplet"] == pytest.approx((3 * 1.0 + 2 * 0.5) / 5)
    assert pooled["stage_seconds_per_triplet"] == pytest.approx({"detect": 0.4, "trajectory": 0.1})
    assert sorted(pooled["jobs"]) == [1, 2]
    assert by[("single", "b")]["reason"] == "failed: frames 0-2: unreadable"
    assert by[("single", "all")]["status"] == "incomplete" and by[("single", "all")]["mean_cm"] is None
    for s in ("a", "b", "all"):
        row = by[("papf", s)]
        assert not row["available"] and row["reason"].startswith("not available: configuration 'papf' needs")
        assert row["mean_cm"] is None and row["std_cm"] is None and row["seconds_per_triplet"] is None
    md = table_markdown({"title": "T", "commit": "abc1234", "rows": rows})
    assert "| s-det | all | 12.5 | 5.6 | 12.5 |" in md and "| papf | a | not available: configuration" in md
    assert "- commit: abc1234" in md


def test_refused_configurations_keep_the_pipelines_reason():
    ok, refused = resolve_configs(["single", "st-det-pred"], lambda c: resolve_config(c))
    assert [c.name for c in ok] == ["single"]
    # every configuration exists now; st-det-pred without a library is refused, with the pipeline's words
    assert "st-det-pred" in refused and "needs an exemplar library" in refused["st-det-pred"]


def test_torso_turns_find_the_large_turns_only():
    fps = 20.0
    phi = np.concatenate([np.zeros(20), np.linspace(0, np.pi, 10), np.full(20, np.pi), np.pi + np.linspace(0, 0.3, 20)])
    phi = (phi + np.pi) % (2 * np.pi) - np.pi  # wrapped, as stored
    spans = torso_turns(list(range(100, 170)), phi, fps)
    assert len(spans) == 1
    a, b = spans[0]
    assert 100 + 10 <= a <= 100 + 20 and 100 + 29 <= b <= 100 + 40


def test_figure5_writes_a_png(tmp_path, rng):
    doc = result("single", "a", [10.0, None, 20.0])
    f, e = error_curve(doc)
    assert f.tolist() == [0, 1, 2] and np.isnan(e[1]) and e[2] == 20.0
    det = (rng.integers(0, 3, 200), rng.uniform(0, 80, 200))
    path = tmp_path / "fig.png"
    figure5(SequenceCurves("a", 20.0, {"single": (f, e)}, det, [(1, 2)]), path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.integration
def test_bench_table_runs_one_submission_and_writes_table_and_figures(tmp_path, tiny_library_path):
    write_scene(tmp_path / "data" / "scene", n_frames=6, seed=3)
    env = dict(os.environ, POSETRELLIS_HOME=str(tmp_path / "home"), PYTHONWARNINGS="ignore")
    for key in ("POSETRELLIS_DATABASE_URL", "POSETRELLIS_BROKER_URL"):
        env.pop(key, None)
    cmd = [sys.executable, "-m", "services.cli", "bench", "table", "--data", str(tmp_path / "data")]
    cmd += ["--configs", "s-det,papf", "--library", str(tiny_library_path), "--workers", "1", "--chunk-size", "3"]
    cmd += ["--out", str(tmp_path / "out"), "--timeout", "400"]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=500)
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads((tmp_path / "out" / "table.json").read_text())
    rows = {(r["config"], r["sequence"]): r for r in doc["rows"]}
    assert set(rows) == {("s-det", "scene"), ("s-det", "all"), ("papf", "scene"), ("papf", "all")}
    sdet = rows[("s-det", "all")]
    assert sdet["status"] == "done" and sdet["person_frames_truth"] == 6 and sdet["frames"] == 6
    assert sdet["answered"] + sdet["missed"] == 6 and sdet["seconds_per_triplet"] > 0
    papf = rows[("papf", "all")]  # refused until the particle filter exists; then a row like any other
    assert papf["status"] == "done" or papf["reason"].startswith("not available:")
    assert doc["submission_id"] is not None and doc["library"]["content_hash"] and doc["configs"]["s-det"]["temporal"]
    assert doc["peak_memory"] and all(m["mib"] > 0 for m in doc["peak_memory"])
    assert (tmp_path / "out" / "figure5-scene.png").exists() and "| s-det | all |" in (
        tmp_path / "out" / "table.md"
    ).read_text()


def test_reference_distances_per_joint_against_pose2sim_markers(rng):
    from services.bench.reference import POSE2SIM_MARKERS, reference_distances
    from services.body.model import JOINT_NAMES, forward_kinematics
    from services.io.trc import TrcData

    ours = forward_kinematics(np.zeros((4, 13)), np.tile([0.0, 0.0, 1.2], (4, 1)))
    names = sorted({m for ms in POSE2SIM_MARKERS.values() for m in ms})
    pts = np.zeros((4, len(names), 3))
    for j, joint in enumerate(JOINT_NAMES):
        for m in POSE2SIM_MARKERS.get(joint, ()):
            pts[:, names.index(m)] = ours[:, j] + [0.0, 0.0, 0.05 * (joint == "l_wrist")]
    pts[:, names.index("Head")] += [0, 0, 0.1]
    pts[:, names.index("Nose")] -= [0, 0, 0.1]  # their mean is our head centre
    trc = TrcData(tuple(names), np.arange(4), np.arange(4) / 20, pts, 20.0, "m")
    frames = []
    for i in range(4):
        people = [] if i == 3 else [{"id": 0, "joints": {n: list(ours[i, j]) for j, n in enumerate(JOINT_NAMES)}}]
        if i == 1:  # a person in the background does not count
            people.append({"id": 5, "joints": {n: list(ours[i, j] + [3.0, 0, 0]) for j, n in enumerate(JOINT_NAMES)}})
        frames.append({"index": i, "people": people})
    out = reference_distances({"sequence": {"fps": 20}, "frames": frames}, trc)
    assert (out["frames"], out["answered"], out["missed"], out["other_answers"]) == (4, 3, 1, 1)
    assert "torso" not in out["joints"] and out["joints"]["head"]["median_cm"] == pytest.approx(0.0, abs=1e-9)
    assert out["joints"]["l_wrist"]["median_cm"] == pytest.approx(5.0) and out["joints"]["r_wrist"]["n"] == 3


def test_bench_reference_cli_prints_per_joint_distances(tmp_path, capsys):
    from services.bench.reference import POSE2SIM_MARKERS
    from services.body.model import JOINT_NAMES, forward_kinematics
    from services.io.trc import format_trc, zup_to_pose2sim_yup

    ours = forward_kinematics(np.zeros((3, 13)), np.tile([0.5, 0.0, 1.2], (3, 1)))
    names = tuple(sorted({m for ms in POSE2SIM_MARKERS.values() for m in ms}))
    pts = np.zeros((3, len(names), 3))
    for j, joint in enumerate(JOINT_NAMES):
        for m in POSE2SIM_MARKERS.get(joint, ()):
            pts[:, names.index(m)] = ours[:, j] + [0.02, 0.0, 0.0]
    (tmp_path / "seq" / "reference").mkdir(parents=True)
    (tmp_path / "seq" / "reference" / "p2s.trc").write_text(format_trc(zup_to_pose2sim_yup(pts), names, range(3), 60))
    frames = [
        {"index": i, "people": [{"id": 0, "joints": {n: list(ours[i, j]) for j, n in enumerate(JOINT_NAMES)}}]}
        for i in range(3)
    ]
    (tmp_path / "r.json").write_text(json.dumps({"sequence": {"fps": 60}, "frames": frames}))
    args = ["bench", "reference", str(tmp_path / "r.json"), "--sequence", str(tmp_path / "seq")]
    assert main([*args, "--json", str(tmp_path / "d.json")]) == 0
    printed = capsys.readouterr().out
    assert "r_wrist" in printed and "3 of 3 frames answered near the reference, 0 missed" in printed
    doc = json.loads((tmp_path / "d.json").read_text())
    assert doc["joints"]["l_elbow"]["median_cm"] == pytest.approx(2.0)
    assert main(["bench", "reference", str(tmp_path / "r.json")]) == 2


def test_the_rows_from_the_stored_table_inputs_equal_those_from_the_whole_results():
    from services.pipeline.result import table_input

    results = [
        result("s-det", "b", [10.0, 20.0, None], missed=1, seconds=1.0, job=2),
        result("s-det", "a", [5.0, 15.0], false=1, seconds=0.5, job=1),
        result("single", "a", [30.0, 8.0], job=3),
    ]
    # an answer without a smoothed pose, one without an error, and what the table does not read
    results[2]["frames"][0]["people"].append({"id": 1, "error_cm": None, "smoothed": None, "joints": [1.0] * 24})
    results[2]["frames"][1]["people"][0]["smoothed"] = None
    results[2]["summary"]["mean_error_cm"] = 19.0
    inputs = [json.loads(json.dumps(table_input(r))) for r in results]  # as stored (JSON) and read back
    args = (["single", "s-det"], {}, [{"config": "single", "sequence": "b", "error": "x"}], ["a", "b"])
    assert table_rows(inputs, *args) == table_rows(results, *args)
    assert "joints" not in json.dumps(inputs) and len(inputs[0]["frames"]) == 2  # the frame without people left out
