import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from services.persistence.models import Base
from services.persistence.schema import alembic_config
from tests.helpers.servers import fresh_pg_database

TABLES = {
    "users",
    "api_tokens",
    "sequences",
    "submissions",
    "jobs",
    "job_chunks",
    "frame_observations",
    "frame_results",
    "frame_evaluations",
    "libraries",
    "workers",
    "task_runs",
    "job_checkpoints",
}


def check_round_trip(url: str) -> None:
    cfg = alembic_config(url)
    command.upgrade(cfg, "head")
    engine = create_engine(url)
    try:
        names = set(inspect(engine).get_table_names())
        assert names >= TABLES and "alembic_version" in names
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ: {diff}"
        command.downgrade(cfg, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
        command.upgrade(cfg, "head")
        assert set(inspect(engine).get_table_names()) >= TABLES
    finally:
        engine.dispose()


def test_upgrade_and_downgrade_on_empty_sqlite(tmp_path):
    check_round_trip(f"sqlite:///{tmp_path / 'db.sqlite'}")


@pytest.mark.integration
def test_upgrade_and_downgrade_on_empty_postgresql():
    with fresh_pg_database() as url:
        check_round_trip(url)


def check_old_temporal_configs_keep_their_angle_error(url: str) -> None:
    """Revision 0010: a job stored before the per-component hypothesis errors gets the key as null (it ran
    with the single angle error) and reads back so; a job that has the key, or has no temporal section,
    is left as it was; downgrade removes only the null the upgrade wrote."""
    from sqlalchemy import select, update

    from services.persistence import repositories as repo
    from services.persistence.db import dispose_engines, transaction
    from services.persistence.models import Job
    from services.pipeline.config import PipelineConfig, job_config
    from tests.services.persistence.test_repositories import stored

    cfg = alembic_config(url)
    command.upgrade(cfg, "0009")
    old = job_config("s-det").to_dict()
    del old["temporal"]["hypothesis_angle_std_by_dof_deg"]
    new = job_config("s-det", {"temporal": {"hypothesis_angle_std_by_dof_deg": [5.0] * 13}}).to_dict()
    single = {"name": "single"}
    ids = []
    with transaction(url) as s:
        rec = repo.get_or_create_sequence(s, stored())
        for doc in (old, new, single):
            ids.append(repo.create_job(s, rec, doc["name"], {}, [(0, 19)], 20).id)
        for job_id, doc in zip(ids, (old, new, single), strict=True):
            s.execute(update(Job).where(Job.id == job_id).values(config=doc))
    dispose_engines()
    command.upgrade(cfg, "head")
    with transaction(url) as s:
        got = dict(s.execute(select(Job.id, Job.config)).all())
    dispose_engines()
    assert got[ids[0]]["temporal"]["hypothesis_angle_std_by_dof_deg"] is None
    kept = {k: v for k, v in got[ids[0]]["temporal"].items() if k != "hypothesis_angle_std_by_dof_deg"}
    assert kept == old["temporal"]
    assert PipelineConfig.from_dict(got[ids[0]]).temporal.hypothesis_angle_std_by_dof_deg is None
    assert got[ids[1]] == new and got[ids[2]] == single
    command.downgrade(cfg, "0009")
    with transaction(url) as s:
        back = dict(s.execute(select(Job.id, Job.config)).all())
    dispose_engines()
    assert back[ids[0]] == old and back[ids[1]] == new and back[ids[2]] == single


def test_jobs_stored_before_the_per_component_errors_keep_their_angle_error_on_sqlite(tmp_path):
    check_old_temporal_configs_keep_their_angle_error(f"sqlite:///{tmp_path / 'db.sqlite'}")


@pytest.mark.integration
def test_jobs_stored_before_the_per_component_errors_keep_their_angle_error_on_postgresql():
    with fresh_pg_database() as url:
        check_old_temporal_configs_keep_their_angle_error(url)


def check_checkpoints_move_to_their_table_and_back(url: str) -> None:
    """Revision 0011: each job's checkpoint (a blob with its frames, a tracking-only JSON state, one from before
    the temporal stage at ``frames_tracked``) moves to ``job_checkpoints`` with its contents; a job without
    one gets no row; downgrade puts every one back in its job's row."""
    import sqlalchemy as sa

    from services.persistence import repositories as repo
    from services.persistence.db import dispose_engines, transaction
    from tests.services.persistence.test_repositories import stored

    cfg = alembic_config(url)
    command.upgrade(cfg, "0010")
    jobs = sa.table(
        "jobs",
        sa.column("id", sa.Integer),
        sa.column("frames_tracked", sa.Integer),
        sa.column("trajectory_state", sa.JSON),
        sa.column("trajectory_blob", sa.LargeBinary),
        sa.column("checkpoint_frames", sa.Integer),
    )
    blob = bytes(range(256)) * 64
    rows = [
        {"frames_tracked": 12, "trajectory_state": None, "trajectory_blob": blob, "checkpoint_frames": 10},
        {"frames_tracked": 4, "trajectory_state": {"next_id": 2}, "trajectory_blob": None, "checkpoint_frames": None},
        {"frames_tracked": 0, "trajectory_state": None, "trajectory_blob": None, "checkpoint_frames": None},
    ]
    with transaction(url) as s:
        rec = repo.get_or_create_sequence(s, stored())
        ids = [repo.create_job(s, rec, "s-det", {}, [(0, 19)], 20).id for _ in rows]
        for job_id, row in zip(ids, rows, strict=True):
            s.execute(sa.update(jobs).where(jobs.c.id == job_id).values(**row))
    dispose_engines()
    command.upgrade(cfg, "head")
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            checkpoints = sa.table(
                "job_checkpoints",
                sa.column("job_id", sa.Integer),
                sa.column("frames", sa.Integer),
                sa.column("state", sa.JSON),
                sa.column("blob", sa.LargeBinary),
            )
            got = {r.job_id: (r.frames, r.state, r.blob) for r in conn.execute(sa.select(checkpoints))}
        assert got == {ids[0]: (10, None, blob), ids[1]: (4, {"next_id": 2}, None)}
        # the jobs' chunks are still there: with foreign keys enforced, SQLite deleted them with the old jobs table
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT COUNT(*) FROM job_chunks")).scalar() == len(ids)
        assert "trajectory_blob" not in {c["name"] for c in inspect(engine).get_columns("jobs")}
        command.downgrade(cfg, "0010")
        with engine.connect() as conn:
            back = conn.execute(sa.select(jobs).where(jobs.c.id.in_(ids)).order_by(jobs.c.id)).all()
        assert [{k: v for k, v in r._mapping.items() if k != "id"} for r in back] == [
            {**rows[0]},
            {**rows[1], "checkpoint_frames": 4},
            {**rows[2]},
        ]
        assert "job_checkpoints" not in inspect(engine).get_table_names()
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT COUNT(*) FROM job_chunks")).scalar() == len(ids)
    finally:
        engine.dispose()
        dispose_engines()


def test_checkpoints_move_to_their_table_and_back_on_sqlite(tmp_path):
    check_checkpoints_move_to_their_table_and_back(f"sqlite:///{tmp_path / 'db.sqlite'}")


@pytest.mark.integration
def test_checkpoints_move_to_their_table_and_back_on_postgresql():
    with fresh_pg_database() as url:
        check_checkpoints_move_to_their_table_and_back(url)
