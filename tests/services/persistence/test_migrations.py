import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from services.persistence.models import Base
from services.persistence.schema import alembic_config
from tests.helpers.servers import fresh_pg_database

TABLES = {
    "users",
    "api_tokens",
    "sequences",
    "submissions",
    "jobs",
    "job_chunks",
    "frame_observations",
    "frame_results",
    "frame_evaluations",
    "libraries",
    "workers",
    "task_runs",
}


def check_round_trip(url: str) -> None:
    cfg = alembic_config(url)
    command.upgrade(cfg, "head")
    engine = create_engine(url)
    try:
        names = set(inspect(engine).get_table_names())
        assert names >= TABLES and "alembic_version" in names
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ: {diff}"
        command.downgrade(cfg, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
        command.upgrade(cfg, "head")
        assert set(inspect(engine).get_table_names()) >= TABLES
    finally:
        engine.dispose()


def test_upgrade_and_downgrade_on_empty_sqlite(tmp_path):
    check_round_trip(f"sqlite:///{tmp_path / 'db.sqlite'}")


@pytest.mark.integration
def test_upgrade_and_downgrade_on_empty_postgresql():
    with fresh_pg_database() as url:
        check_round_trip(url)
