"""Each job keeps the id of the token that queued it (``owner``), so that a token's queue can be bounded; a job
may be ``cancelled``.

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
        batch.drop_constraint(op.f("ck_jobs_state"), type_="check")
        batch.create_check_constraint(op.f("ck_jobs_state"), STATES)
    op.create_index(op.f("ix_jobs_owner_state"), "jobs", ["owner", "state"])


def downgrade() -> None:
    op.drop_index(op.f("ix_jobs_owner_state"), table_name="jobs")
    op.execute("UPDATE jobs SET state = 'failed' WHERE state = 'cancelled'")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_constraint(op.f("ck_jobs_state"), type_="check")
        batch.create_check_constraint(op.f("ck_jobs_state"), OLD_STATES)
        batch.drop_column("owner")
