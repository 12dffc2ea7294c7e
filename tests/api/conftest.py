"""The API against the real PostgreSQL (a fresh database per module) and Redis (a database of its own,
emptied before and after: no worker consumes it, so the tasks the tests enqueue stay there)."""

from __future__ import annotations

import io
import itertools
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from services.persistence import repositories as repo
from services.persistence.db import reset_engines, transaction
from services.persistence.schema import upgrade_database
from services.settings import Settings
from tests.helpers.scenes import write_scene
from tests.helpers.servers import REDIS_URL, fresh_pg_database, require_redis

REDIS_DB = 11
_names = itertools.count()


def zipped(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
    return buf.getvalue()


@pytest.fixture(scope="module")
def pg_settings(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Settings]:
    import redis

    require_redis()
    broker = REDIS_URL.rstrip("/") + f"/{REDIS_DB}"
    redis.Redis.from_url(broker).flushdb()
    with fresh_pg_database() as url:
        s = Settings(home=tmp_path_factory.mktemp("home"), database_url=url, broker_url=broker)
        s.ensure_home()
        upgrade_database(url)
        yield s
        reset_engines()
    redis.Redis.from_url(broker).flushdb()


@pytest.fixture(scope="module")
def api(pg_settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(pg_settings), raise_server_exceptions=False) as c:
        yield c


def new_user(settings: Settings) -> dict[str, str]:
    with transaction(settings.database_url) as s:
        token = repo.create_user(s, f"user{next(_names)}")[1]
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture
def ada(pg_settings: Settings) -> dict[str, str]:
    return new_user(pg_settings)


@pytest.fixture
def bob(pg_settings: Settings) -> dict[str, str]:
    return new_user(pg_settings)


@pytest.fixture(scope="session")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("scene") / "scene", n_frames=3)


@pytest.fixture(scope="session")
def scene_zip(scene_dir: Path) -> bytes:
    return zipped(scene_dir)


def upload(api: TestClient, auth: dict[str, str], data: bytes, name: str = "scene.zip") -> dict:
    r = api.post("/v1/sequences", headers=auth, files={"file": (name, data, "application/zip")})
    assert r.status_code == 201, r.text
    return dict(r.json())
