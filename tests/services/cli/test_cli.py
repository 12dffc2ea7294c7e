import json
import subprocess
import sys

import pytest

from services.cli import main
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from tests.services.io.test_sequence import make_sequence


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("calib", "inspect", "bench"):
        assert cmd in out


def test_unknown_command_and_bad_options_exit_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'frobnicate'" in err[0]
    with pytest.raises(SystemExit) as exc:
        main(["bench", "render", "--seconds", "abc"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_inspect_prints_a_summary(tmp_path, capsys):
    make_sequence(tmp_path, n=3)
    assert main(["inspect", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "frames     3 (0..2) from frames/ at 20 fps" in out
    assert "camera     cam2: 640x480" in out and "1 background frames" in out
    assert "truth      3 frames, people [0]" in out and "masks      yes" in out


def test_inspect_refuses_a_broken_sequence_with_one_line(tmp_path, capsys):
    write_calibration(default_rig(), tmp_path / "calibration.json")
    assert main(["inspect", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("posetrellis inspect: error: ") and "neither frames/ nor videos/" in err[0]


def test_bench_render_prints_and_writes_figures(tmp_path, capsys):
    out_json = tmp_path / "render.json"
    assert main(["bench", "render", "--seconds", "0.05", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "perspective silhouette" in out and "640x480" in out and "64x96" in out
    doc = json.loads(out_json.read_text())
    assert {r["what"] for r in doc["rows"]} >= {"perspective silhouette", "orthographic silhouette"}
    assert all(r["per_second"] > 0 for r in doc["rows"])
    assert main(["bench", "render", "--seconds", "0"]) == 2
    assert "--seconds must be positive" in capsys.readouterr().err


def test_console_script_runs_as_a_process(tmp_path):
    make_sequence(tmp_path, n=1, gt=False, masks=False, background=0)
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "inspect", str(tmp_path / "nope")], capture_output=True, text=True
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "no such sequence directory" in done.stderr
