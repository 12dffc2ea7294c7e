"""Alembic environment: the URL comes from `-x url=...`, else the Settings object."""

from __future__ import annotations

from alembic import context

from services.persistence.db import make_engine, migration_connection
from services.persistence.models import Base
from services.settings import Settings

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    x = context.get_x_argument(as_dictionary=True)
    if x.get("url"):
        return str(x["url"])
    attr = config.attributes.get("url")
    if attr:
        return str(attr)
    return Settings().database_url


def run_migrations_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(_url())
    # on SQLite with foreign keys off while batch mode drops and recreates tables (else their rows' dependants go)
    with migration_connection(engine) as conn:
        context.configure(connection=conn, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
    engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
