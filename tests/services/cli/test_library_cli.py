import json

from services.cli import main
from tests.services.hypotheses.conftest import micro_params


def test_library_build_and_info(tmp_path, capsys):
    params = tmp_path / "params.json"
    d = micro_params().to_dict()
    del d["preset"], d["elevations_deg"]
    params.write_text(json.dumps(d))
    out = tmp_path / "lib.ptlib"
    code = main(
        [
            "library",
            "build",
            "--preset",
            "tiny",
            "--params",
            str(params),
            "--elevations",
            "25",
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "252 poses" in text and "1 elevation set(s) 25 deg" in text and "held-out" not in text
    header = json.loads((out / "header.json").read_text())
    assert header["params"]["elevations_deg"] == [25.0] and header["params"]["preset"] == "tiny"
    assert main(["library", "info", str(out), "--verify"]) == 0
    info = capsys.readouterr().out
    assert "content hash verified" in info and header["content_hash"][:16] in info


def test_library_build_user_errors_are_one_line(tmp_path, capsys):
    assert main(["library", "build", "--preset", "tiny", "--out", str(tmp_path / "x"), "--elevations", "a,b"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["posetrellis library: error: --elevations must be comma-separated degrees, got 'a,b'"]
    assert main(["library", "build", "--preset", "tiny", "--out", str(tmp_path / "x"), "--elevations", "95"]) == 2
    assert "elevations_deg must be one or more angles in [-10, 80]" in capsys.readouterr().err
    assert main(["library", "info", str(tmp_path / "nothing")]) == 2
    assert "no library folder" in capsys.readouterr().err


def test_library_build_one_shard_and_estimate(tmp_path, capsys):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({k: v for k, v in micro_params().to_dict().items() if k != "preset"}))
    out = tmp_path / "lib.ptlib"
    assert (
        main(["library", "build", "--preset", "tiny", "--params", str(params), "--out", str(out), "--shard", "5"]) == 0
    )
    assert "shard 5 of 6" in capsys.readouterr().out
    assert (
        main(["library", "build", "--preset", "tiny", "--params", str(params), "--out", str(out), "--shard", "6"]) == 2
    )
    assert "--shard must be in 0..5" in capsys.readouterr().err
    assert main(["library", "build", "--preset", "tiny", "--params", str(params), "--out", str(out), "--estimate"]) == 0
    text = capsys.readouterr().out
    assert "collision-free 252" in text and "poses/s on one core" in text and "extrapolated" in text
