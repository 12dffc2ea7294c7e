"""Finding large torso turns in the ground truth, and the filter's errors around them."""

from __future__ import annotations

import numpy as np
import pytest

from services.bench.papf import Turn, heading_speed, torso_turns, turn_report


def _heading() -> np.ndarray:
    # still, a half turn in one second at 20 fps (across the +-180 degree seam), still, then a slow drift
    phi = np.concatenate([np.full(20, 2.0), 2.0 + np.linspace(0, np.pi, 21)[1:], np.full(20, 2.0 + np.pi)])
    phi = np.concatenate([phi, phi[-1] + np.radians(1.0) * np.arange(1, 41)])  # 20 deg/s
    return np.angle(np.exp(1j * phi))


def test_a_fast_half_turn_is_found_across_the_seam_and_a_slow_drift_is_not():
    phi = _heading()
    v = heading_speed(phi, 20.0)
    assert v[30] == pytest.approx(180.0, rel=0.05) and abs(v[90]) == pytest.approx(20.0, rel=0.05)
    turns = torso_turns(np.arange(len(phi)), phi, 20.0, person=3)
    assert len(turns) == 1
    t = turns[0]
    assert t.person == 3 and t.turn_deg == pytest.approx(180.0, abs=20.0) and 17 <= t.start <= 21 <= 38 <= t.end <= 42
    # the other way round is a turn of -180 degrees
    back = torso_turns(np.arange(len(phi)), -phi, 20.0)
    assert len(back) == 1 and back[0].turn_deg == pytest.approx(-180.0, abs=20.0)
    with pytest.raises(ValueError, match="one heading per frame"):
        torso_turns([0, 1], [0.0], 20.0)


def test_the_turn_report_averages_the_windows_and_says_when_the_heading_was_lost():
    turn = Turn(person=0, start=10, end=14, turn_deg=170.0, peak_deg_s=200.0)
    errors = {i: 5.0 if i < 10 else 20.0 for i in range(0, 30)}
    kept = {i: 10.0 for i in range(0, 30)}
    lost = {i: 10.0 if i < 10 else 150.0 for i in range(0, 30)}
    r = turn_report(turn, errors, kept, before=5, after=5)
    assert r["error_cm_before"] == 5.0 and r["error_cm_during"] == 20.0 and r["error_cm_after"] == 20.0
    assert r["heading_error_deg_after"] == 10.0 and not r["lost"]
    assert turn_report(turn, errors, lost)["lost"]
    # no answers after the turn: nothing to say it was lost
    assert not turn_report(turn, {}, {i: 150.0 for i in range(15)})["lost"]


def test_the_command_writes_its_json_and_refuses_a_sequence_without_true_angles(tmp_path, capsys):
    import json

    from services.cli import main
    from tests.helpers.scenes import write_scene

    scene = write_scene(tmp_path / "seq", n_frames=3, pace=0.1, angles=True, empty_frames=2)
    out = tmp_path / "p.json"
    argv = ["bench", "papf", "--data", str(scene), "--no-progress", "--set", "particles=10"]
    assert main([*argv, "--frames", "2", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["frames"] == 2 and doc["papf"]["particles"] == 10 and doc["summary"]["person_frames_truth"] == 2
    assert "bench papf: 1 sequence(s)" in capsys.readouterr().out
    (scene / "groundtruth_angles.json").unlink()
    assert main(argv) == 2
    assert "no groundtruth_angles.json" in capsys.readouterr().err
