import argparse
import json

import pytest

from services.cli import bench_hypotheses
from services.cli.errors import CliError
from services.hypotheses import build_library
from tests.services.hypotheses.conftest import micro_params


def _run(argv):
    parser = argparse.ArgumentParser()
    bench_hypotheses.register_bench(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["hypotheses", *argv])
    return args.handler(args)


@pytest.fixture(scope="module")
def micro_lib(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "micro.ptlib"
    build_library(micro_params(), out, workers=1, progress=False)
    return out


def test_bench_on_synthetic_frames_prints_and_writes_the_figures(micro_lib, tmp_path, capsys):
    out = tmp_path / "b.json"
    assert _run(["--synthetic", "2", "--library", str(micro_lib), "--library", str(micro_lib), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "<=10cm" in text and "ms/triplet" in text and "2 synthetic frames" in text
    doc = json.loads(out.read_text())
    assert doc["frames"] == 2 and len(doc["rows"]) == 2
    row = doc["rows"][0]
    assert row["people_frames"] == 2 and 0.0 <= row["within_10cm"] <= row["within_15cm"] <= 1.0
    assert row["candidates_per_person"] > 0 and row["ms_per_view"] > 0 and row["nodes_visited_per_view"] > 0
    assert doc["scaling"]["log_log_slope"] is None  # one library size: no slope


def test_bench_user_errors(micro_lib, tmp_path):
    with pytest.raises(CliError, match="either --data DIR or --synthetic N"):
        _run(["--library", str(micro_lib)])
    with pytest.raises(CliError, match="holds no sequence"):
        _run(["--data", str(tmp_path), "--library", str(micro_lib)])
    with pytest.raises(ValueError, match="unknown hypotheses parameter"):
        _run(["--synthetic", "1", "--library", str(micro_lib), "--set", "nbest=3"])
