"""Persistence: SQLAlchemy models, Alembic migrations, the repository of tours."""
