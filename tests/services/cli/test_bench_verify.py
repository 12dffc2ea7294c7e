"""``posetrellis bench verify`` on a small model scene with a micro library."""

from __future__ import annotations

import json

import pytest

from services.cli import main
from services.hypotheses import build_library
from tests.helpers.scenes import write_scene
from tests.services.hypotheses.conftest import micro_params


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("bv")
    scene = write_scene(root / "scene", n_frames=8)
    lib = build_library(micro_params(), root / "micro.ptlib", workers=1, progress=False)
    return scene, lib


def test_bench_verify_prints_and_writes_the_figures(setup, tmp_path, capsys):
    scene, lib = setup
    out = tmp_path / "bv.json"
    argv = ["bench", "verify", "--data", str(scene), "--library", str(lib.path), "--frames", "8", "--stride", "1"]
    assert main([*argv, "--json", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "verifications per CPU second" in text and "speed-up" in text and "top10" in text
    doc = json.loads(out.read_text())
    a = doc["summary"]["all"]
    assert a["n"] >= 2 and len(doc["rows"]) == a["n"]
    # verification only re-ranks the candidates: the oracle bounds every answer from below
    assert a["oracle_cm"] <= a["top10_cm"] <= a["top1_cm"]
    assert a["oracle_cm"] <= a["exhaustive_top1_cm"]
    assert doc["summary"]["verifications_per_s"] > 0 and doc["summary"]["speedup"] >= 1.0
    assert doc["library"] == lib.content_hash


def test_bench_verify_refuses_a_bad_setting(setup, capsys):
    scene, lib = setup
    argv = ["bench", "verify", "--data", str(scene), "--library", str(lib.path), "--set", "back_weight=3"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "back_weight must be between 0 and 1" in err[0]
