"""Shared fixtures: the real data folder beside the project, fixed random generators."""

from __future__ import annotations

import os
from pathlib import Path

from services.threads import default_single_threaded

# as in the CLI and the workers: one compute thread, so that results here equal theirs bit for bit
default_single_threaded()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path | None:
    """``POSETRELLIS_DATA`` if set, else ``../shared/data`` beside the repository, if it exists."""
    env = os.environ.get("POSETRELLIS_DATA")
    path = Path(env) if env else REPO.parent / "shared" / "data"
    return path if path.is_dir() else None


@pytest.fixture
def shared_data() -> Path:
    """The real data folder (see ../shared/data/README.md); tests that need it skip without it."""
    path = shared_data_dir()
    if path is None:
        pytest.skip("real data folder not found: set POSETRELLIS_DATA or place shared/data beside the repo")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny exemplar library, built once per test session and saved (workers load it from disk)."""
    from services.hypotheses import build_library, preset

    path = tmp_path_factory.mktemp("lib") / "tiny.ptlib"
    build_library(preset("tiny"), path, workers=1, progress=False)
    return path


_FAILED: list[str] = []


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.failed:
        _FAILED.append(f"{report.nodeid} ({report.when})" if report.when != "call" else report.nodeid)


def pytest_unconfigure(config: pytest.Config) -> None:
    # CI shows only the end of the output, and on CI pytest prints assertion diffs in full (a JPEG's
    # bytes, once): the names of the failed tests come last, one line each
    if _FAILED:
        print(f"\nfailed ({len(_FAILED)}):", *_FAILED, sep="\n  ", flush=True)
