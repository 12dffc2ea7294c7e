"""The local worker pools that ``run``, ``bench scale`` and ``bench table`` start."""

from __future__ import annotations

import subprocess

import pytest

from services.cli import jobs
from services.cli.errors import CliError
from services.settings import Settings


class _Started:
    """Stands in for the worker process: writes what a worker would to its log, and stays alive."""

    def __init__(self, cmd, env, stdout, stderr, start_new_session):
        stdout.write(b"[...] local-x@h ready.\n" if "ready" in env.get("FAKE_POOL", "") else b"starting\n")
        self.returncode = None

    def poll(self):
        return self.returncode


def test_each_pool_waits_for_its_own_ready(tmp_path, monkeypatch):
    settings = Settings(home=tmp_path)
    monkeypatch.setattr(subprocess, "Popen", _Started)
    monkeypatch.setenv("FAKE_POOL", "ready")
    first, log1 = jobs.start_local_workers(settings, 1)
    jobs.wait_ready(first, log1, timeout=1.0)
    # a second pool of the same command: the first's "ready" in the logs must not count for it
    monkeypatch.setenv("FAKE_POOL", "slow")
    second, log2 = jobs.start_local_workers(settings, 2)
    assert log2 != log1 and log1.parent == log2.parent == tmp_path / "logs"
    with pytest.raises(CliError, match=r"not ready after 0\.3 s"):
        jobs.wait_ready(second, log2, timeout=0.3)
