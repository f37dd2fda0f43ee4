"""The service's registry: tokens, instruments, captures, jobs, calibrations and measurements, in one database.

SQLAlchemy 2 typed models on portable column types only (strings, text, integers, doubles, timestamps), so
the default, an SQLite file ``DIR/registry.sqlite``, and a ``postgresql://`` URL run the same code. The
schema is made and changed by the Alembic migrations shipped in ``calib/service/migrations`` (never ``create_all``):
:class:`Registry` runs them up to the newest when it opens a database, so a fresh directory, an old registry
and an up-to-date one all come out at the same schema.

JSON documents (a job's payload, a calibration's record, the mapping a capture was read with) are stored
as text, written by :func:`calib.core.fileio.dumps`. Timestamps are UTC.
"""

from __future__ import annotations

import datetime as dt
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    DateTime,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    create_engine,
    event,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError, OperationalError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, declared_attr, mapped_column, sessionmaker
from sqlalchemy.types import TypeDecorator

from calib.core.errors import InputError

if TYPE_CHECKING:
    import sqlite3

    from sqlalchemy.engine import Dialect
    from sqlalchemy.pool import ConnectionPoolEntry

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
DATABASE_FILE = "registry.sqlite"
ROLES = ("read", "calibrate", "admin")
"""Token roles, each allowed what the ones before it are: read GETs; calibrate also uploads and starts jobs;
admin also manages tokens and deletes."""
JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")
ENDED = ("succeeded", "failed", "cancelled")
INSTRUMENT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
SHA256_HEX = re.compile(r"[0-9a-f]{64}")
NAMING = {"ix": "ix_%(column_0_label)s", "uq": "uq_%(table_name)s_%(column_0_name)s",
          "ck": "ck_%(table_name)s_%(constraint_name)s", "fk": "fk_%(table_name)s_%(column_0_name)s",
          "pk": "pk_%(table_name)s"}
"""Constraint names fixed by convention, so later migrations can name what they alter on every database."""


def check_instrument(value: str) -> str:
    """``value`` if it is an instrument id: 1 to 64 letters, digits, ``.``, ``_``, ``-``, starting with a letter
    or digit, without ``..`` (an id is safe in a path, a URL and a log line)."""
    if not isinstance(value, str) or not INSTRUMENT_ID.fullmatch(value) or ".." in value:
        raise InputError(f"instrument id {str(value)[:80]!r} is not allowed: use 1 to 64 letters, digits, '.', '_' "
                         "or '-', starting with a letter or digit, without '..'")
    return value


RECORD_ID = re.compile(r"[0-9a-f]{16}")
"""Ids of tokens, jobs, calibrations and measurements: 16 lower-case hex digits (:func:`new_id`)."""


def new_id() -> str:
    import secrets

    return secrets.token_hex(8)


_Row = TypeVar("_Row")


def found(session: Session, model: type[_Row], value: str, what: str) -> _Row:
    """The ``model`` row of id ``value``; :class:`calib.core.errors.NotFound` if there is none, or if ``value`` is
    no id at all (looked up only once it is one: a NUL or a megabyte of text never reaches the database)."""
    from calib.core.errors import NotFound

    row = session.get(model, value) if isinstance(value, str) and RECORD_ID.fullmatch(value) else None
    if row is None:
        raise NotFound(f"no {what} {str(value)[:40]!r}")
    return row


def check_capture_id(value: str) -> str:
    """``value`` if it is a capture id (the 64 lower-case hex digits of its sha256)."""
    if not SHA256_HEX.fullmatch(value):
        raise InputError(f"capture id {value[:80]!r} is not a sha256: 64 hex digits (0-9, a-f)")
    return value


def now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def iso(moment: dt.datetime | None) -> str | None:
    """A timestamp as ISO 8601 UTC text (``2026-01-02T03:04:05.678901Z``), ``None`` kept."""
    return None if moment is None else moment.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class UTCDateTime(TypeDecorator[dt.datetime]):
    """A timestamp stored as naive UTC (what every database keeps alike) and read back aware, in UTC."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        if value is not None:
            if value.tzinfo is None:
                raise ValueError("registry timestamps must be timezone-aware")
            value = value.astimezone(dt.UTC).replace(tzinfo=None)
        return value

    def process_result_value(self, value: Any | None, dialect: Dialect) -> dt.datetime | None:
        return None if value is None else value.replace(tzinfo=dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Token(Base):
    """An API token: only its salted hash is kept (:mod:`calib.service.tokens`)."""

    __tablename__ = "tokens"
    __table_args__ = (CheckConstraint(f"role IN ({', '.join(map(repr, ROLES))})", name="role"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    salt: Mapped[str] = mapped_column(String(64))
    hash: Mapped[str] = mapped_column(String(160))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())

    def record(self) -> dict:
        """What the API answers of the token: its id, name, role and times (neither its salt nor its hash)."""
        return {"id": self.id, "name": self.name, "role": self.role, "created_at": iso(self.created_at),
                "revoked_at": iso(self.revoked_at)}


class Instrument(Base):
    """An instrument captures were uploaded for; its row is made with its first capture."""

    __tablename__ = "instruments"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())

    def record(self) -> dict:
        """Its id and when it was registered."""
        return {"id": self.id, "created_at": iso(self.created_at)}


class Capture(Base):
    """A stored capture: its file is ``captures/<2 hex>/<sha256>.<ext>`` under the data directory (``path``)."""

    __tablename__ = "captures"
    __table_args__ = (Index("ix_captures_instrument_created_at", "instrument", "created_at"),)

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    instrument: Mapped[str] = mapped_column(ForeignKey("instruments.id"))
    format: Mapped[str] = mapped_column(String(16))
    samples: Mapped[int] = mapped_column(BigInteger)
    fs: Mapped[float] = mapped_column(Double)
    reference_delay_s: Mapped[float] = mapped_column(Double)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    path: Mapped[str] = mapped_column(String(255))
    reading: Mapped[str] = mapped_column(Text)
    """JSON: ``{"layout": Layout.record(), "options": {...}}``, what reads the file again as it was validated."""
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())

    def record(self) -> dict:
        """What the API answers of the capture: its columns but the file's path, ``reading`` as JSON."""
        import json

        return {"id": self.id, "sha256": self.sha256, "instrument": self.instrument, "samples": self.samples,
                "fs": self.fs, "reference_delay_s": self.reference_delay_s, "format": self.format,
                "size_bytes": self.size_bytes, "reading": json.loads(self.reading), "created_at": iso(self.created_at)}


class Job(Base):
    """Work the service runs (a calibration, a measurement): its state lives here, not in a process."""

    __tablename__ = "jobs"
    __table_args__ = (CheckConstraint(f"state IN ({', '.join(map(repr, JOB_STATES))})", name="state"),
                      Index("ix_jobs_state_created_at", "state", "created_at"),
                      Index("ix_jobs_owner_state", "owner", "state"),
                      Index("ix_jobs_owner_idempotency_key", "owner", "idempotency_key", unique=True))

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    owner: Mapped[str | None] = mapped_column(String(32))
    """The id of the token that queued the job (a token's queue is bounded:
    :data:`calib.service.jobs.QUEUE_PER_TOKEN`)."""
    idempotency_key: Mapped[str | None] = mapped_column(String(128))
    """The ``Idempotency-Key`` of the request that made it: the same key from the same token is the same job."""
    lease_owner: Mapped[str | None] = mapped_column(String(32))
    """The server (its instance id) whose lease holds the running job."""
    lease_until: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    """When the lease runs out unless renewed: then another server takes the job."""
    interruptions: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    """Runs lost to a server's death or stop (never a reason to fail the job)."""
    failures: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    """Runs whose worker process died (the job's own failures: :data:`calib.service.jobs.MAX_ATTEMPTS` fail it)."""
    state: Mapped[str] = mapped_column(String(16), default="queued")
    progress: Mapped[float] = mapped_column(Double, default=0.0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    payload: Mapped[str] = mapped_column(Text)
    result: Mapped[str | None] = mapped_column(String(64))
    """The id of the row the job made (a calibration, a measurement), once it succeeded."""
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())


class _InstrumentRecord:
    """Columns of a result the service keeps: an id, its instrument, the JSON record, when it was made."""

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    instrument: Mapped[str] = mapped_column(ForeignKey("instruments.id"))
    record: Mapped[str] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())

    if TYPE_CHECKING:
        __tablename__: str          # each mapped subclass's own

    @declared_attr.directive
    def __table_args__(cls) -> tuple[Index]:
        return (Index(f"ix_{cls.__tablename__}_instrument_created_at", "instrument", "created_at"),)


class Calibration(_InstrumentRecord, Base):
    """A calibration's record: every key of ``calib calibrate --json``."""

    __tablename__ = "calibrations"

    capture: Mapped[str | None] = mapped_column(ForeignKey("captures.id"))
    """The capture calibrated on; ``None`` for a joint calibration (its record lists its captures)."""


class Measurement(_InstrumentRecord, Base):
    """A distance measured on a capture with a stored calibration (no search)."""

    __tablename__ = "measurements"

    capture: Mapped[str] = mapped_column(ForeignKey("captures.id"))
    calibration: Mapped[str] = mapped_column(ForeignKey("calibrations.id"))


def default_url(data_dir: str | Path) -> str:
    return f"sqlite:///{Path(data_dir).resolve() / DATABASE_FILE}"


def upgrade(engine: Engine) -> None:
    """Run the shipped migrations on ``engine``'s database up to the newest (nothing when it is there already)."""
    from alembic import command
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, "head")


def _sqlite_foreign_keys(connection: sqlite3.Connection, _record: ConnectionPoolEntry) -> None:
    connection.execute("PRAGMA foreign_keys = ON")


URL_VARIABLE = "CALIB_DATABASE_URL"
"""The environment variable a registry's URL is read from when ``--database`` is not given (``..._FILE``: a file
whose first line is the URL), so that a password never shows in the process list."""


def environment_url() -> str | None:
    """The registry's URL from the environment: ``$CALIB_DATABASE_URL``, else the first line of the file
    ``$CALIB_DATABASE_URL_FILE`` names; ``None`` where neither is set; :class:`InputError` for a file that
    cannot be read or is empty."""
    if os.environ.get(URL_VARIABLE):
        return os.environ[URL_VARIABLE]
    name = os.environ.get(f"{URL_VARIABLE}_FILE")
    if not name:
        return None
    try:
        with open(name) as fh:
            line = fh.readline().strip()
    except OSError as exc:
        raise InputError(f"${URL_VARIABLE}_FILE {name!r}: {exc.strerror}") from None
    if not line:
        raise InputError(f"${URL_VARIABLE}_FILE {name!r} is empty: its first line is the URL")
    return line


def _private(database: str | None) -> None:
    """An SQLite registry's file readable by its owner alone (0600: it holds the tokens' hashes), made so before
    SQLite first opens it (its journals take the file's mode)."""
    if not database or database == ":memory:" or database.startswith("file:"):
        return
    path = Path(database)
    if not path.exists():
        os.close(os.open(path, os.O_CREAT | os.O_WRONLY, 0o600))
    if path.stat().st_mode & 0o077:
        path.chmod(0o600)


class Registry:
    """The registry of a data directory: the database (migrated on opening) and its sessions.

    Parameters
    ----------
    data_dir : path
        The service's directory (made if missing): the SQLite file and the captures live there.
    database_url : str, optional
        An SQLAlchemy URL (``postgresql://user@host/db``); default ``sqlite:///DIR/registry.sqlite``.
    """

    def __init__(self, data_dir: str | os.PathLike[str], database_url: str | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        url = database_url or default_url(self.data_dir)
        try:
            parsed = make_url(url)
            self.engine = create_engine(parsed)
        except ArgumentError as exc:
            raise InputError(f"--database {url!r} is not a database URL ({exc})") from None
        except ImportError as exc:
            raise InputError(f"--database {parsed.render_as_string(hide_password=True)}: its driver is not "
                             f"installed ({exc})") from None
        self.url = self.engine.url.render_as_string(hide_password=True)
        if self.engine.dialect.name == "sqlite":
            event.listen(self.engine, "connect", _sqlite_foreign_keys)
            _private(self.engine.url.database)
        try:
            upgrade(self.engine)
        except OperationalError as exc:
            self.engine.dispose()
            raise InputError(f"cannot open the registry {self.url}: {exc.orig}") from None
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)

    def session(self) -> Session:
        """A new session (``with registry.session() as s, s.begin(): ...`` commits or rolls back)."""
        return self.sessions()

    def close(self) -> None:
        """Close the database's connections (the engine's pool)."""
        self.engine.dispose()

    def __enter__(self) -> Registry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Registry", "Token", "Instrument", "Capture", "Job", "Calibration", "Measurement", "ROLES", "JOB_STATES",
           "ENDED", "URL_VARIABLE", "environment_url",
           "check_instrument", "check_capture_id", "upgrade"]
