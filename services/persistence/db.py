"""Engines and sessions. Repositories take a session and never commit; callers open the
transaction at the boundary (``with session.begin():``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.close()


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL, a 30 s busy timeout and foreign keys."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": 30})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=5)


_ENGINES: dict[str, Engine] = {}


def engine_for(url: str) -> Engine:
    """One engine per URL per process (workers reuse it across tasks)."""
    engine = _ENGINES.get(url)
    if engine is None:
        engine = _ENGINES[url] = make_engine(url)
    return engine


@contextmanager
def migration_connection(engine: Engine) -> Iterator[Connection]:
    """A connection of ``engine`` for schema migrations, in one transaction; on SQLite, foreign keys are not
    enforced while it runs and are checked before it commits.

    Alembic's batch mode changes a SQLite table by copying it to a new one and dropping the old one, and with
    foreign keys enforced SQLite deletes the rows that refer to a dropped table (``ON DELETE CASCADE``): every
    chunk, frame record and result of every job went with a change to ``jobs``. Alembic's documentation says
    to turn the pragma off for batch migrations; it cannot be changed inside a transaction, hence before it.

    Raises
    ------
    RuntimeError
        If the migrated SQLite database has rows whose foreign keys point nowhere (nothing is committed).
    """
    sqlite = engine.dialect.name == "sqlite"
    with engine.connect() as conn:
        if sqlite:
            conn.exec_driver_sql("PRAGMA foreign_keys=OFF")
            conn.commit()
        try:
            with conn.begin():
                yield conn
                if sqlite:
                    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").all()
                    if broken:
                        raise RuntimeError(f"the migration left rows whose foreign keys point nowhere: {broken[:5]}")
        finally:
            if sqlite:
                conn.exec_driver_sql("PRAGMA foreign_keys=ON")
                conn.commit()


_FACTORIES: dict[str, sessionmaker[Session]] = {}
_AFTER_COMMIT = "posetrellis_after_commit"


def _run_after_commit(session: Session) -> None:
    callbacks = session.info.pop(_AFTER_COMMIT, [])
    for fn in callbacks:
        fn()


def _drop_after_commit(session: Session, *_: Any) -> None:
    session.info.pop(_AFTER_COMMIT, None)


def _factory(engine: Engine) -> sessionmaker[Session]:
    factory = sessionmaker(bind=engine, expire_on_commit=False)
    event.listen(factory, "after_commit", _run_after_commit)
    event.listen(factory, "after_rollback", _drop_after_commit)
    return factory


def session_factory(url: str) -> sessionmaker[Session]:
    """One session factory per URL per process; its sessions run :func:`after_commit` callbacks."""
    factory = _FACTORIES.get(url)
    if factory is None:
        factory = _FACTORIES[url] = _factory(engine_for(url))
    return factory


def private_session_factory(url: str) -> sessionmaker[Session]:
    """A session factory on an engine of its own, which :func:`dispose_engines` never touches: for a
    thread of a process that forks (a worker's heartbeat), whose children dispose the shared engines."""
    return _factory(make_engine(url))


def after_commit(session: Session, fn: Callable[[], None]) -> None:
    """Call ``fn`` once the transaction the session is in commits, and never if it rolls back.

    For side effects that must not run before the data they refer to is visible to others: a
    task message sent before its job's rows commit can reach a worker that does not find them.
    """
    session.info.setdefault(_AFTER_COMMIT, []).append(fn)


@contextmanager
def transaction(url: str) -> Iterator[Session]:
    """A session inside one transaction: committed on success, rolled back on error."""
    session = session_factory(url)()
    try:
        with session.begin():
            yield session
    finally:
        session.close()


def database_problem(url: str) -> str | None:
    """None when the database answers, otherwise why not (one line, without the password)."""
    try:
        with engine_for(url).connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        msg = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        return f"{type(exc).__name__}: {msg[0] if msg else ''}"
    return None


def dispose_engines() -> None:
    """Close pooled connections (after a fork, or when the database was restarted)."""
    for engine in _ENGINES.values():
        engine.dispose()


def reset_engines() -> None:
    """Forget every engine and session factory (tests that create databases per test)."""
    dispose_engines()
    _ENGINES.clear()
    _FACTORIES.clear()
