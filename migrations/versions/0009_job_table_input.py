"""a finished job's table input: what a benchmark's Table 1 rows read of its result, kept with the job

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17 05:00:00

``GET /v1/benchmarks/{id}`` built every finished job's whole result document on each request to compute
its table; the part the table reads (``services.pipeline.result.table_input``) is stored the first time
and read from then on (a finished job's result does not change).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("table_input", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("table_input")
