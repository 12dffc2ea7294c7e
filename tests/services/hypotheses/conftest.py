"""Shared libraries for the hypothesis tests: built once per session, in memory."""

from __future__ import annotations

import pytest

from services.hypotheses.build import build_in_memory
from services.hypotheses.library import Library, LibraryParams, preset


def micro_params(**overrides: object) -> LibraryParams:
    """A library small enough to build several times in a test: 4 headings, a few arm states."""
    d = LibraryParams(
        preset="custom",
        states=(4, 1, 1, (10.0, 90.0), (0.0, 60.0), 1, (15.0, 90.0), (10.0, 90.0), (0.0, 60.0), 1, (15.0, 90.0), 1, 1),
        elevations_deg=(15.0, 30.0),
        n_train=40,
        n_validate=0,
        shard_poses=100,
    ).to_dict()
    d.update(overrides)
    return LibraryParams.from_dict(d)


@pytest.fixture(scope="session")
def tiny_library() -> Library:
    return build_in_memory(preset("tiny"))
