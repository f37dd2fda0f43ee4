"""The registry's first schema: tokens, instruments, captures, and the jobs, calibrations and measurements
tables the service's workers fill.

Revision ID: 0001
Revises:
Create Date: 2026-01-01
"""

import datetime

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def _timestamps(*names: str, nullable: bool = False) -> list[sa.Column[datetime.datetime]]:
    return [sa.Column(name, sa.DateTime(), nullable=nullable) for name in names]


def upgrade() -> None:
    op.create_table(
        "tokens",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("salt", sa.String(64), nullable=False),
        sa.Column("hash", sa.String(160), nullable=False),
        *_timestamps("created_at"),
        *_timestamps("revoked_at", nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_tokens")),
        sa.CheckConstraint("role IN ('read', 'calibrate', 'admin')", name=op.f("ck_tokens_role")),
    )
    op.create_table(
        "instruments",
        sa.Column("id", sa.String(64), nullable=False),
        *_timestamps("created_at"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_instruments")),
    )
    op.create_table(
        "captures",
        sa.Column("id", sa.String(64), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("instrument", sa.String(64), nullable=False),
        sa.Column("format", sa.String(16), nullable=False),
        sa.Column("samples", sa.BigInteger(), nullable=False),
        sa.Column("fs", sa.Double(), nullable=False),
        sa.Column("reference_delay_s", sa.Double(), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("path", sa.String(255), nullable=False),
        sa.Column("reading", sa.Text(), nullable=False),
        *_timestamps("created_at"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_captures")),
        sa.UniqueConstraint("sha256", name=op.f("uq_captures_sha256")),
        sa.ForeignKeyConstraint(["instrument"], ["instruments.id"], name=op.f("fk_captures_instrument")),
    )
    op.create_index(op.f("ix_captures_instrument_created_at"), "captures", ["instrument", "created_at"])
    op.create_table(
        "jobs",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("progress", sa.Double(), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("payload", sa.Text(), nullable=False),
        sa.Column("result", sa.String(64), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        *_timestamps("created_at", "updated_at"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_jobs")),
        sa.CheckConstraint("state IN ('queued', 'running', 'succeeded', 'failed')", name=op.f("ck_jobs_state")),
    )
    op.create_index(op.f("ix_jobs_state_created_at"), "jobs", ["state", "created_at"])
    op.create_table(
        "calibrations",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("instrument", sa.String(64), nullable=False),
        sa.Column("capture", sa.String(64), nullable=True),
        sa.Column("record", sa.Text(), nullable=False),
        *_timestamps("created_at"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_calibrations")),
        sa.ForeignKeyConstraint(["instrument"], ["instruments.id"], name=op.f("fk_calibrations_instrument")),
        sa.ForeignKeyConstraint(["capture"], ["captures.id"], name=op.f("fk_calibrations_capture")),
    )
    op.create_index(op.f("ix_calibrations_instrument_created_at"), "calibrations", ["instrument", "created_at"])
    op.create_table(
        "measurements",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("instrument", sa.String(64), nullable=False),
        sa.Column("capture", sa.String(64), nullable=False),
        sa.Column("calibration", sa.String(32), nullable=False),
        sa.Column("record", sa.Text(), nullable=False),
        *_timestamps("created_at"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_measurements")),
        sa.ForeignKeyConstraint(["instrument"], ["instruments.id"], name=op.f("fk_measurements_instrument")),
        sa.ForeignKeyConstraint(["capture"], ["captures.id"], name=op.f("fk_measurements_capture")),
        sa.ForeignKeyConstraint(["calibration"], ["calibrations.id"], name=op.f("fk_measurements_calibration")),
    )
    op.create_index(op.f("ix_measurements_instrument_created_at"), "measurements", ["instrument", "created_at"])


def downgrade() -> None:
    for table in ("measurements", "calibrations", "jobs", "captures", "instruments", "tokens"):
        op.drop_table(table)
