"""Jobs for replicas: each keeps the token that queued it (``owner``: a token's queue is bounded) and the key of
the request (``idempotency_key``: a retried POST makes no second job); it is held by a lease (``lease_owner``,
``lease_until``: the server that runs it renews it, another takes it once it expires); server deaths
(``interruptions``) are counted apart from the job's own failures (``failures``); a job may be ``cancelled``.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-25
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


STATES = "state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')"
OLD_STATES = "state IN ('queued', 'running', 'succeeded', 'failed')"


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:        # SQLite: the table made again, with the new constraint
        batch.add_column(sa.Column("owner", sa.String(32), nullable=True))
        batch.add_column(sa.Column("idempotency_key", sa.String(128), nullable=True))
        batch.add_column(sa.Column("lease_owner", sa.String(32), nullable=True))
        batch.add_column(sa.Column("lease_until", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("interruptions", sa.Integer(), nullable=False, server_default="0"))
        batch.add_column(sa.Column("failures", sa.Integer(), nullable=False, server_default="0"))
        batch.drop_constraint(op.f("ck_jobs_state"), type_="check")
        batch.create_check_constraint(op.f("ck_jobs_state"), STATES)
    op.create_index(op.f("ix_jobs_owner_state"), "jobs", ["owner", "state"])
    op.create_index(op.f("ix_jobs_owner_idempotency_key"), "jobs", ["owner", "idempotency_key"], unique=True)


def downgrade() -> None:
    op.drop_index(op.f("ix_jobs_owner_idempotency_key"), table_name="jobs")
    op.drop_index(op.f("ix_jobs_owner_state"), table_name="jobs")
    op.execute("UPDATE jobs SET state = 'failed' WHERE state = 'cancelled'")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_constraint(op.f("ck_jobs_state"), type_="check")
        batch.create_check_constraint(op.f("ck_jobs_state"), OLD_STATES)
        for column in ("failures", "interruptions", "lease_until", "lease_owner", "idempotency_key", "owner"):
            batch.drop_column(column)
