"""The database schema: Alembic migrations (``migrations/``) are its only source."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

from services.persistence.db import engine_for, migration_connection

MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"


def alembic_config(url: str) -> Config:
    """An Alembic configuration for the database at ``url`` (the ``alembic`` command's, in code)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["url"] = url
    return cfg


def upgrade_database(url: str) -> None:
    """Bring the database at ``url`` to the newest schema (``alembic upgrade head``), in one transaction."""
    with migration_connection(engine_for(url)) as conn:
        cfg = alembic_config(url)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")
