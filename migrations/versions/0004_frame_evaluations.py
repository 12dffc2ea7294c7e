"""frame_evaluations: per frame, the true people and how many were answered, missed, answered falsely

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 18:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "frame_evaluations",
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("frame_index", sa.Integer(), primary_key=True),
        sa.Column("truth", sa.Integer(), nullable=False),
        sa.Column("answered", sa.Integer(), nullable=False),
        sa.Column("false_answers", sa.Integer(), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("frame_evaluations")
