"""worker liveness: a heartbeat row per worker, and which worker and delivery hold a chunk or a trajectory stage

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-16 23:45:00

Lost work is found from the workers' heartbeats (``workers.last_seen``) rather than from how long a
chunk has been running: a chunk held by a live worker is never sent again, one held by a worker that
stopped beating is sent again at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "workers",
        sa.Column("name", sa.String(200), primary_key=True),
        sa.Column("host", sa.String(200), nullable=False),
        sa.Column("pid", sa.Integer(), nullable=False),
        sa.Column("queues", sa.String(200), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("last_seen", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_workers_last_seen", "workers", ["last_seen"])
    with op.batch_alter_table("job_chunks") as batch:
        batch.add_column(sa.Column("node", sa.String(200), nullable=True))
        batch.add_column(sa.Column("task_id", sa.String(64), nullable=True))
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("trajectory_node", sa.String(200), nullable=True))
        batch.add_column(sa.Column("trajectory_task", sa.String(64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("trajectory_task")
        batch.drop_column("trajectory_node")
    with op.batch_alter_table("job_chunks") as batch:
        batch.drop_column("task_id")
        batch.drop_column("node")
    op.drop_index("ix_workers_last_seen", table_name="workers")
    op.drop_table("workers")
