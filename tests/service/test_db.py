"""The Alembic migrations build exactly the schema the models describe, on SQLite and PostgreSQL."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from api.db import engine_for, migrate
from api.models import Base


def test_migrations_match_the_models_and_run_twice(any_settings):
    migrate(any_settings.database)
    migrate(any_settings.database)  # every start migrates: a second run changes nothing
    with engine_for(any_settings.database).connect() as connection:
        differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert differences == []
