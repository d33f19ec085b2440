"""Engines, sessions and migrations for SQLite and PostgreSQL alike."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS = Path(__file__).parent / "migrations"


_engines: dict[str, Engine] = {}


def engine_for(url: str) -> Engine:
    """One engine (and connection pool) per database URL and process."""
    if url not in _engines:
        _engines[url] = _create(url)
    return _engines[url]


# A request holds its session's connection from the token check to the response, across
# FastAPI's threadpool (40 threads): a pool smaller than that starves under load, every
# thread waiting for a connection that a request needing a thread holds.
POOL = {"pool_size": 10, "max_overflow": 50, "pool_timeout": 30}


def _create(url: str) -> Engine:
    if url.startswith("sqlite"):
        Path(url.split("///", 1)[1]).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, **POOL)
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True, **POOL)


def forget_inherited_connections() -> None:
    """In a forked child: leave the parent's pooled connections to the parent, open new ones."""
    for engine in _engines.values():
        engine.dispose(close=False)


def _sqlite_pragmas(connection, _record) -> None:
    # The API and the worker processes share the file: WAL lets readers run beside a writer.
    cursor = connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


@functools.lru_cache(maxsize=8)
def session_factory(url: str) -> sessionmaker[Session]:
    return sessionmaker(engine_for(url), expire_on_commit=False)


@contextmanager
def session_scope(url: str) -> Iterator[Session]:
    """A session that commits when the block ends and rolls back when it raises."""
    with session_factory(url)() as session, session.begin():
        yield session


def migrate(url: str) -> None:
    """Brings the database to the newest schema (Alembic `upgrade head`)."""
    from alembic import command
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["engine"] = engine_for(url)
    command.upgrade(config, "head")
