"""the trajectory stage's checkpoint in a table of its own

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17 10:30:00

The checkpoint (``trajectory_state`` JSON or ``trajectory_blob``, and ``checkpoint_frames``) lived in the
``jobs`` row: 10.5 MB after 200 frames of ``s-det-pred``. SQLite keeps a row's columns in one record, so
every read of a job's later columns walked the blob's overflow pages (8 ms per status poll) and every
update of the row (progress, heartbeats, several a second while a job runs) wrote it again. The
checkpoint moves to ``job_checkpoints`` (one row per job, written only when the stage checkpoints), with
its contents; downgrade moves it back.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "job_checkpoints",
        sa.Column("job_id", sa.Integer(), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("frames", sa.Integer(), nullable=False),
        sa.Column("state", sa.JSON(), nullable=True),
        sa.Column("blob", sa.LargeBinary(), nullable=True),
    )
    # jobs from before the temporal stage have no checkpoint_frames: their checkpoint is at frames_tracked; a
    # state written as None is the JSON null (no checkpoint), not SQL's
    op.execute(
        "INSERT INTO job_checkpoints (job_id, frames, state, blob) "
        "SELECT id, COALESCE(checkpoint_frames, frames_tracked), trajectory_state, trajectory_blob FROM jobs "
        "WHERE trajectory_blob IS NOT NULL "
        "OR (trajectory_state IS NOT NULL AND CAST(trajectory_state AS TEXT) <> 'null')"
    )
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("trajectory_state")
        batch.drop_column("trajectory_blob")
        batch.drop_column("checkpoint_frames")


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("trajectory_state", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("trajectory_blob", sa.LargeBinary(), nullable=True))
        batch.add_column(sa.Column("checkpoint_frames", sa.Integer(), nullable=True))
    op.execute(
        "UPDATE jobs SET "
        "trajectory_state = (SELECT c.state FROM job_checkpoints c WHERE c.job_id = jobs.id), "
        "trajectory_blob = (SELECT c.blob FROM job_checkpoints c WHERE c.job_id = jobs.id), "
        "checkpoint_frames = (SELECT c.frames FROM job_checkpoints c WHERE c.job_id = jobs.id) "
        "WHERE id IN (SELECT job_id FROM job_checkpoints)"
    )
    op.drop_table("job_checkpoints")
