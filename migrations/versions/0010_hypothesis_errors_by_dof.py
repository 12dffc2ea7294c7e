"""jobs stored before the per-component hypothesis errors keep the single angle error they ran with

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-17 08:00:00

``temporal.hypothesis_angle_std_by_dof_deg`` (13 values, one per pose component) replaced the single
``temporal.hypothesis_angle_std_deg`` in the transitions between hypotheses, with a default that is not
null. A job stored before it ran with the single value; its configuration lacks the key and would read
back with the new default, so its stored configuration would no longer say what it ran with (and a
redelivered task of an unfinished one would compute with another). This revision writes the key as
null into every stored configuration with a ``temporal`` section that lacks it: such a job reads back,
and recomputes, exactly as it ran. Downgrade removes the key where it is null.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

KEY = "hypothesis_angle_std_by_dof_deg"

_jobs = sa.table("jobs", sa.column("id", sa.Integer()), sa.column("config", sa.JSON()))


def _rewrite(change: Any) -> None:
    bind = op.get_bind()
    for job_id, config in bind.execute(sa.select(_jobs.c.id, _jobs.c.config)).all():
        if not isinstance(config, dict) or not isinstance(config.get("temporal"), dict):
            continue
        temporal = dict(config["temporal"])
        if change(temporal):
            bind.execute(sa.update(_jobs).where(_jobs.c.id == job_id).values(config={**config, "temporal": temporal}))


def _add(temporal: dict[str, Any]) -> bool:
    if KEY in temporal:
        return False
    temporal[KEY] = None
    return True


def _remove(temporal: dict[str, Any]) -> bool:
    if KEY not in temporal or temporal[KEY] is not None:
        return False
    del temporal[KEY]
    return True


def upgrade() -> None:
    _rewrite(_add)


def downgrade() -> None:
    _rewrite(_remove)
