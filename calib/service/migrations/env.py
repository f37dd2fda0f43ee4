"""Alembic environment of the registry: run by :func:`calib.service.registry.upgrade` on the connection it shares
(``config.attributes["connection"]``), or on ``sqlalchemy.url`` when Alembic is driven some other way."""

from typing import Any, cast

from alembic import context
from sqlalchemy import Connection, create_engine

from calib.service.registry import Base

config = context.config


def _configure(**options: Any) -> None:
    context.configure(target_metadata=Base.metadata, **options)
    with context.begin_transaction():
        context.run_migrations()


def _online(connection: Connection) -> None:
    # batch mode: SQLite alters a table by copying it, which later migrations will need
    _configure(connection=connection, render_as_batch=connection.dialect.name == "sqlite")


def run() -> None:
    """Run the migrations: offline as SQL, on the shared connection, or on a connection of ``sqlalchemy.url``."""
    if context.is_offline_mode():
        _configure(url=config.get_main_option("sqlalchemy.url"), literal_binds=True)
        return
    connection = config.attributes.get("connection")
    if connection is not None:
        _online(connection)
        return
    engine = create_engine(cast(str, config.get_main_option("sqlalchemy.url")))     # set when driven this way
    try:
        with engine.begin() as connection:
            _online(connection)
    finally:
        engine.dispose()

run()
