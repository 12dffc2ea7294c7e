import json
from pathlib import Path

import numpy as np
import pytest

from services.hypotheses.library import PRESETS, LibraryParams, load_library, preset
from services.hypotheses.pool import build_library
from services.io.files import FormatError
from services.io.library import FORMAT_VERSION, read_header
from tests.services.hypotheses.conftest import micro_params


def test_params_round_trip_and_validation():
    for name, p in PRESETS.items():
        assert p.preset == name
        assert LibraryParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    assert preset("paper").states == (15, 3, 3, 6, 6, 6, 6, 6, 6, 6, 6, 3, 3)
    with pytest.raises(ValueError, match="unknown library preset 'huge'"):
        preset("huge")
    with pytest.raises(ValueError, match="unknown library parameter"):
        LibraryParams.from_dict({"colour": 1})
    with pytest.raises(ValueError, match="elevations_deg must be distinct and increasing"):
        LibraryParams(elevations_deg=(30.0, 15.0))
    with pytest.raises(ValueError, match="level_steps_px"):
        LibraryParams(level_steps_px=(8, 3, 2, 1))
    with pytest.raises(ValueError, match="states of l_elbow_theta must lie within the joint limits"):
        LibraryParams(states=(15, 1, 1, 5, 5, 3, (-20.0,), 5, 5, 3, 4, 1, 1))
    assert micro_params().with_elevations((40.0, 10.0)).elevations_deg == (10.0, 40.0)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("lib") / "micro.ptlib"
    build_library(micro_params(), out, workers=1, progress=False)
    return out


def test_library_folder_is_memory_mappable_versioned_and_hashed(built):
    header = read_header(built)
    assert header["format_version"] == FORMAT_VERSION and len(header["content_hash"]) == 64
    assert header["params"] == micro_params().to_dict()
    a = np.load(built / "e0_members.npy", mmap_mode="r")
    assert isinstance(a, np.memmap) and list(a.shape) == header["arrays"]["e0_members"]["shape"]
    lib = load_library(built, verify=True)
    assert isinstance(lib.sets[0].members, np.memmap)
    assert load_library(built) is load_library(built)
    assert lib.id == header["content_hash"][:16]
    assert header["counts"]["poses"] == lib.n_poses and header["counts"]["exemplars"] == lib.n_exemplars
    assert [s["nodes_per_level"][-1] for s in header["elevation_sets"]] == [s.n_exemplars for s in lib.sets]
    assert "seconds_total" in header["build"]


def test_tampered_or_foreign_libraries_are_refused(built, tmp_path):
    import shutil

    copy = tmp_path / "copy.ptlib"
    shutil.copytree(built, copy)
    f = copy / "e1_tpl_pts.npy"
    data = bytearray(f.read_bytes())
    data[-1] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="content hash"):
        load_library(copy, verify=True)
    header = json.loads((copy / "header.json").read_text())
    header["format_version"] = 99
    (copy / "header.json").write_text(json.dumps(header))
    with pytest.raises(FormatError, match="format version 99"):
        load_library(copy)
    with pytest.raises(FileNotFoundError, match="no library folder"):
        load_library(tmp_path / "missing.ptlib")


def test_the_hash_covers_the_thresholds_from_version_2_and_version_1_still_verifies(built, tmp_path):
    import shutil

    from services.io.library import content_hash, read_arrays, rehashed

    copy = tmp_path / "thr.ptlib"
    shutil.copytree(built, copy)
    header = json.loads((copy / "header.json").read_text())
    header["elevation_sets"][0]["thresholds_px"][0] += 1.0
    (copy / "header.json").write_text(json.dumps(header))
    with pytest.raises(FormatError, match="content hash"):
        load_library(copy, verify=True)
    arrays = read_arrays(copy, header)
    new = rehashed(header, arrays)
    assert new["content_hash"] != read_header(built)["content_hash"]
    (copy / "header.json").write_text(json.dumps(new))
    assert load_library(copy, verify=True).sets[0].thresholds[0] == header["elevation_sets"][0]["thresholds_px"][0]
    # a version 1 library (built before the thresholds were hashed) reads and verifies as before
    v1 = dict(new, format_version=1, content_hash=content_hash(new["params"], arrays))
    (copy / "header.json").write_text(json.dumps(v1))
    assert load_library(copy, verify=True).content_hash == content_hash(new["params"], arrays)


def test_the_package_imports_no_service_layer():
    import subprocess
    import sys

    code = (
        "import sys, importlib; importlib.import_module('services.hypotheses'); "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sqlalchemy', 'celery', 'fastapi', 'redis', 'workers', "
        "'api') or m.startswith(('services.settings', 'services.persistence'))]; print(','.join(bad))"
    )
    repo = Path(__file__).resolve().parents[3]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=repo)
    assert done.stdout.strip() == ""
