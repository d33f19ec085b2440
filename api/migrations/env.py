"""Alembic runs against the engine `api.db.migrate` hands it (SQLite or PostgreSQL)."""

from alembic import context

from api.models import Base

engine = context.config.attributes["engine"]
with engine.begin() as connection:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    context.run_migrations()
