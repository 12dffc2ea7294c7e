"""jobs stored before the estimated seed's noise floor and the head top keep the pre-processing they ran with

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-17 11:20:00

Two pre-processing parameters came with defaults that change results: ``preprocess.seed_estimate_var_min``
(15; the variance floor of background models seeded with the empty scene estimated from the sequence,
which before used ``mog2_var_min``) and ``preprocess.head_top_width_m`` (0.15 m; a hand raised above the
head no longer counts as the person's top, which before was the highest voxel, as width 0 is). A job
stored before them lacks the keys and would read back, and recompute, with the new defaults. This
revision writes the values it ran with into every stored configuration's ``preprocess`` section that
lacks them: ``seed_estimate_var_min`` = its own ``mog2_var_min`` (6 by default) and
``head_top_width_m`` = 0. Downgrade removes the keys where they hold exactly those values.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

SEED = "seed_estimate_var_min"
HEAD = "head_top_width_m"
MOG2_VAR_MIN_DEFAULT = 6.0
"""``preprocess.mog2_var_min``'s default when these keys came (a configuration without it ran with it)."""

_jobs = sa.table("jobs", sa.column("id", sa.Integer()), sa.column("config", sa.JSON()))


def _old_values(preprocess: dict[str, Any]) -> dict[str, float]:
    return {SEED: float(preprocess.get("mog2_var_min", MOG2_VAR_MIN_DEFAULT)), HEAD: 0.0}


def _rewrite(change: Any) -> None:
    bind = op.get_bind()
    for job_id, config in bind.execute(sa.select(_jobs.c.id, _jobs.c.config)).all():
        if not isinstance(config, dict) or not isinstance(config.get("preprocess"), dict):
            continue
        preprocess = dict(config["preprocess"])
        if change(preprocess):
            bind.execute(
                sa.update(_jobs).where(_jobs.c.id == job_id).values(config={**config, "preprocess": preprocess})
            )


def _add(preprocess: dict[str, Any]) -> bool:
    missing = {k: v for k, v in _old_values(preprocess).items() if k not in preprocess}
    preprocess.update(missing)
    return bool(missing)


def _remove(preprocess: dict[str, Any]) -> bool:
    old = _old_values(preprocess)
    written = [k for k, v in old.items() if k in preprocess and preprocess[k] == v]
    for k in written:
        del preprocess[k]
    return bool(written)


def upgrade() -> None:
    _rewrite(_add)


def downgrade() -> None:
    _rewrite(_remove)
