"""frame_results.log_likelihood: the verification score of each answer

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 20:20:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("frame_results") as batch:
        batch.add_column(sa.Column("log_likelihood", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("frame_results") as batch:
        batch.drop_column("log_likelihood")
