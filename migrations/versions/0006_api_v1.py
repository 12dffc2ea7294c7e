"""API v1: registered exemplar libraries; sequence records per user (stored bytes stay shared)

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 23:50:00

A sequence record belonged to whoever uploaded its content first, and a second user uploading the
same content got that record back: the content hash is now unique per user, not overall (the
stored files stay content-addressed and shared). Jobs and sequences get an index on their owner,
which every API query filters by. A chunk counts the frames it has done while it runs
(``job_chunks.frames_done``), so that progress moves per frame. The ``libraries`` table holds the exemplar libraries a job can
name (``posetrellis library register``).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# SQLite's batch mode rebuilds the table and needs a name for the unnamed constraint of 0001
_NAMES = {"uq": "uq_%(table_name)s_%(column_0_name)s"}


def _old_unique() -> str:
    return "sequences_content_hash_key" if op.get_bind().dialect.name == "postgresql" else "uq_sequences_content_hash"


def upgrade() -> None:
    op.create_table(
        "libraries",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("preset", sa.String(length=40), nullable=True),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column("poses", sa.Integer(), nullable=False),
        sa.Column("exemplars", sa.Integer(), nullable=False),
        sa.Column("path", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("name", name="uq_libraries_name"),
    )
    with op.batch_alter_table("sequences", naming_convention=_NAMES) as batch:
        batch.drop_constraint(_old_unique(), type_="unique")
        batch.create_unique_constraint("uq_sequences_user_content", ["user_id", "content_hash"])
        batch.create_index("ix_sequences_user_id", ["user_id"], unique=False)
    with op.batch_alter_table("jobs") as batch:
        batch.create_index("ix_jobs_user_id", ["user_id"], unique=False)
    with op.batch_alter_table("job_chunks") as batch:
        batch.add_column(sa.Column("frames_done", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("job_chunks") as batch:
        batch.drop_column("frames_done")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_index("ix_jobs_user_id")
    with op.batch_alter_table("sequences", naming_convention=_NAMES) as batch:
        batch.drop_index("ix_sequences_user_id")
        batch.drop_constraint("uq_sequences_user_content", type_="unique")
        batch.create_unique_constraint(_old_unique(), ["content_hash"])
    op.drop_table("libraries")
