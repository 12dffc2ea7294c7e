"""Stage records: observation arrays and evidence in a binary column, the sequence's frame
indices stored once, the trajectory stage's checkpoint

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16 17:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("frame_observations") as batch:
        batch.add_column(sa.Column("data", sa.LargeBinary(), nullable=True))
    with op.batch_alter_table("sequences") as batch:
        batch.add_column(sa.Column("frame_indices", sa.JSON(), nullable=True))
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("trajectory_state", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("trajectory_state")
    with op.batch_alter_table("sequences") as batch:
        batch.drop_column("frame_indices")
    with op.batch_alter_table("frame_observations") as batch:
        batch.drop_column("data")
