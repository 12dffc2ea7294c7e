import json

import numpy as np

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


def test_library_estimate_counts_the_pruning(tmp_path, capsys):
    from services.hypotheses.build import count_poses
    from services.hypotheses.library import LibraryParams
    from services.hypotheses.pruning import fit_occupancy

    d = {k: v for k, v in micro_params().to_dict().items() if k != "preset"}
    d["states"] = list(d["states"])
    d["states"][1] = 3  # three torso bends (-15, 15, 45), of which the learned model keeps one
    base = LibraryParams.from_dict(d)
    clip = np.zeros((4, 13))
    clip[:, 1] = np.deg2rad(40.0)  # nearest 45: the middle bend is pruned, so the sample shard takes 45
    clip[:, 3:11] = np.deg2rad([60.0, 20.0, 0.0, 90.0, 10.0, -20.0, 0.0, 15.0])
    occ = fit_occupancy([clip], base.angle_states())
    assert occ.tilt.sum() == 1
    d.update(pruning=["straight_elbow_twist", "learned"], occupancy=occ.to_dict())
    pruned = LibraryParams.from_dict(d)
    expected = count_poses(pruned)
    assert 0 < expected["valid"] <= expected["kept"] < count_poses(base)["valid"]
    params = tmp_path / "params.json"
    params.write_text(json.dumps(d))
    out = tmp_path / "lib.ptlib"
    assert main(["library", "build", "--preset", "tiny", "--params", str(params), "--out", str(out), "--estimate"]) == 0
    text = capsys.readouterr().out
    assert f"after the pruning straight_elbow_twist+learned {expected['kept']:,}" in text
    assert f"collision-free {expected['valid']:,}" in text and "poses/s on one core" in text
