"""``posetrellis users create|list|revoke`` and ``library register``, and one line (no traceback) when the
database or broker does not answer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from services.cli import main

REPO = Path(__file__).resolve().parents[3]


def test_users_create_list_and_revoke(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("POSETRELLIS_HOME", str(tmp_path))
    from services.settings import get_settings

    get_settings.cache_clear()
    try:
        assert main(["users", "create", "ada"]) == 0
        token = capsys.readouterr().out.strip().splitlines()[-1]
        assert token.startswith("pt_") and len(token) > 30
        assert main(["users", "list"]) == 0
        assert "ada\t1 live token(s)" in capsys.readouterr().out
        assert main(["users", "revoke", "ada"]) == 0
        assert "revoked 1 token(s) of user 'ada'" in capsys.readouterr().out
        assert main(["users", "list"]) == 0
        assert "ada\t0 live token(s)" in capsys.readouterr().out
        assert main(["users", "revoke", "zed"]) == 2
        assert "no user 'zed'" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


def test_library_register(tmp_path, monkeypatch, capsys, tiny_library_path):
    monkeypatch.setenv("POSETRELLIS_HOME", str(tmp_path))
    from services.settings import get_settings

    get_settings.cache_clear()
    try:
        assert main(["library", "register", str(tiny_library_path), "--name", "tiny"]) == 0
        assert "registered library 'tiny'" in capsys.readouterr().out
        assert main(["library", "register", str(tmp_path / "nope"), "--name", "x"]) == 2
        assert "no library folder" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


def test_serve_against_an_unreachable_database_prints_one_line(tmp_path):
    env = {
        **os.environ,
        "POSETRELLIS_HOME": str(tmp_path),
        "POSETRELLIS_DATABASE_URL": "postgresql+psycopg://nobody:secret@127.0.0.1:1/x",
        "PYTHONPATH": str(REPO),
    }
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "serve"], env=env, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posetrellis serve: error: cannot reach the database"), r.stderr
    assert "secret" not in r.stderr and "Traceback" not in r.stderr


def _unreachable_env(tmp_path):
    return {
        **os.environ,
        "POSETRELLIS_HOME": str(tmp_path),
        "POSETRELLIS_DATABASE_URL": "postgresql+psycopg://nobody:secret@127.0.0.1:1/x",
        "PYTHONPATH": str(REPO),
    }


def test_worker_against_an_unreachable_database_prints_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "worker"],
        env=_unreachable_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("posetrellis worker: error: cannot reach the database"), r.stderr
    assert "secret" not in r.stderr and "Traceback" not in r.stderr


def test_a_celery_worker_that_cannot_reach_its_database_stops_before_it_is_ready(tmp_path):
    # started by hand, past the CLI's own check: the worker's start-up refuses too, and never says ready
    env = _unreachable_env(tmp_path)
    env["POSETRELLIS_BROKER_URL"] = f"sqla+sqlite:///{tmp_path / 'broker.db'}"
    cmd = [sys.executable, "-m", "celery", "-A", "workers.app", "worker", "--concurrency", "1", "--loglevel", "INFO"]
    r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert r.returncode != 0
    assert "posetrellis worker: cannot reach the database postgresql+psycopg://nobody:***@127.0.0.1:1/x" in r.stderr
    assert "ready" not in (r.stdout + r.stderr).lower() and "secret" not in r.stderr
