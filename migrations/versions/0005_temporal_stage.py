"""temporal stage: the trajectory checkpoint's binary part and its frame count; jobs stored as s-det before it are single

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16 21:00:00

Before the temporal stage the single-frame configuration was called ``s-det``; that name now means
the List Viterbi over the detections (the paper's "S, det. only"). Jobs stored before this revision
computed the single-frame answer, so they are renamed ``single`` (downgrade renames them back).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("trajectory_blob", sa.LargeBinary(), nullable=True))
        batch.add_column(sa.Column("checkpoint_frames", sa.Integer(), nullable=True))
    op.execute("UPDATE jobs SET config_name = 'single' WHERE config_name = 's-det'")


def downgrade() -> None:
    op.execute("UPDATE jobs SET config_name = 's-det' WHERE config_name = 'single'")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("checkpoint_frames")
        batch.drop_column("trajectory_blob")
