"""``posetrellis fit likelihoods`` on a real synth sequence, and its refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from services.cli import main
from services.hypotheses import build_library
from services.io.likelihoods import read_likelihoods
from tests.services.hypotheses.conftest import micro_params


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fit")
    code = main(["synth", "--preset", "smoke", "--out", str(out), "--seconds", "1", "--empty-frames", "5", "--quiet"])
    assert code == 0
    return out / "smoke_000"


def test_fit_writes_gammas_threshold_and_provenance(smoke, tmp_path, capsys):
    lib = build_library(micro_params(), tmp_path / "micro.ptlib", workers=1, progress=False)
    out = tmp_path / "lik.json"
    argv = ["fit", "likelihoods", "--data", str(smoke), "--library", str(lib.path), "--out", str(out), "--stride", "2"]
    code = main([*argv, "--set", "back_weight=0.25"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "shape per camera" in printed and "clustering threshold" in printed
    fitted = read_likelihoods(out)
    assert 0.3 < fitted.shape.mean < 15.0 and fitted.shape.n >= 3 * 5
    assert fitted.texture is not None and 0.0 < fitted.texture.mean < 1.0
    assert fitted.expand_margin is not None
    prov = fitted.provenance
    assert prov["sequences"] == ["smoke_000"] and prov["command"].startswith("posetrellis fit likelihoods")
    assert prov["command"].endswith("--set back_weight=0.25") and prov["verify"]["back_weight"] == 0.25
    assert prov["library"]["content_hash"] == lib.content_hash
    assert set(prov["cross_validation"]["held_out"]) >= {"top1_error_cm", "speedup", "agreement"}


def test_benchmark_and_unlabelled_sequences_are_refused(smoke, tmp_path, capsys):
    bench = tmp_path / "bench_seq"
    shutil.copytree(smoke, bench)
    meta = json.loads((bench / "synth.json").read_text())
    meta["people"][0]["clips"] = ["dataset-1_bye_normal_001.bvh"]
    (bench / "synth.json").write_text(json.dumps(meta))
    out = tmp_path / "lik.json"
    assert main(["fit", "likelihoods", "--data", str(bench), "--out", str(out), "--set", "back_weight=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "back_weight must be between 0 and 1" in err[0]
    assert main(["fit", "likelihoods", "--data", str(bench), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "benchmark clips (dataset-1_bye_normal_001.bvh)" in err[0]
    (bench / "synth.json").unlink()
    assert main(["fit", "likelihoods", "--data", str(bench), "--out", str(out)]) == 2
    assert "--allow-unlabelled" in capsys.readouterr().err
    assert not out.exists()
    (bench / "groundtruth_angles.json").unlink()
    assert main(["fit", "likelihoods", "--data", str(bench), "--out", str(out), "--allow-unlabelled"]) == 2
    assert "no groundtruth_angles.json" in capsys.readouterr().err


def test_run_refuses_a_bad_likelihoods_file_before_storing_anything(smoke, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("POSETRELLIS_HOME", str(tmp_path / "home"))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "posetrellis-likelihoods", "format_version": 1, "shape": {"k": -1}}))
    argv = ["run", str(smoke), "--config", "single", "--out", str(tmp_path / "r.json"), "--likelihoods", str(bad)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "parts" in err[0]
    assert not (tmp_path / "home").exists() and not (tmp_path / "r.json").exists()
