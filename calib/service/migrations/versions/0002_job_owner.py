"""Each job keeps the id of the token that queued it (``owner``), so that a token's queue can be bounded.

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


def upgrade() -> None:
    op.add_column("jobs", sa.Column("owner", sa.String(32), nullable=True))
    op.create_index(op.f("ix_jobs_owner_state"), "jobs", ["owner", "state"])


def downgrade() -> None:
    op.drop_index(op.f("ix_jobs_owner_state"), table_name="jobs")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("owner")
