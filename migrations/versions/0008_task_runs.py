"""task runs: when, where and for how much CPU each task of a job ran (the pool's timeline)

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-17 04:00:00

One row per delivery that did work: a chunk of stage 1, or one stretch of the trajectory stage (it runs
in several deliveries while stage 1 goes on). ``posetrellis bench scale --timeline`` and ``posetrellis run
--timeline`` read them to show where the worker processes were idle.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "task_runs",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("kind", sa.String(20), nullable=False),
        sa.Column("chunk", sa.Integer(), nullable=True),
        sa.Column("worker", sa.String(200), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("cpu_seconds", sa.Float(), nullable=False),
        sa.Column("frames", sa.Integer(), nullable=False),
    )
    op.create_index("ix_task_runs_job_id", "task_runs", ["job_id"])


def downgrade() -> None:
    op.drop_index("ix_task_runs_job_id", table_name="task_runs")
    op.drop_table("task_runs")
