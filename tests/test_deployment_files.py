"""docker-compose.yml cannot be run here (no Docker engine); check that what it runs exists and parses."""

import shlex
from pathlib import Path

import pytest
import yaml

from services.cli import build_parser
from services.jobs.queue import QUEUES
from services.settings import Settings

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def test_compose_has_the_deployment_the_user_asked_for(compose):
    services = compose["services"]
    assert {"postgres", "redis", "migrate", "api", "worker", "trajectory"} <= set(services)
    for name in ("postgres", "redis", "api", "worker"):
        assert "healthcheck" in services[name], name
    assert set(compose["volumes"]) >= {"data", "pgdata", "redisdata"}
    assert services["migrate"]["command"] == ["alembic", "upgrade", "head"]
    for name in ("api", "worker", "trajectory"):
        deps = services[name]["depends_on"]
        assert deps["migrate"]["condition"] == "service_completed_successfully"
        # the default library the workers preload exists before they start
        assert deps["library"]["condition"] == "service_completed_successfully"


def test_compose_commands_are_valid_cli_invocations(compose):
    parser = build_parser()
    for name in ("api", "worker", "trajectory"):
        cmd = compose["services"][name]["command"]
        assert cmd[0] == "posetrellis"
        args = parser.parse_args(cmd[1:])
        if args.command == "worker":
            assert set(args.queues.split(",")) <= set(QUEUES)
    sh, flag, script = compose["services"]["library"]["command"]
    assert (sh, flag) == ("sh", "-c")
    built = shlex.split(script.split("exec ", 1)[1])
    args = parser.parse_args(built[1:])
    env = compose["x-app"]["environment"]
    assert built[0] == "posetrellis" and args.out == env["POSETRELLIS_LIBRARY"] and f"-d {args.out} " in script
    assert "--beat" in compose["services"]["trajectory"]["command"]
    assert "--beat" not in compose["services"]["worker"]["command"]


def test_compose_environment_names_real_settings(compose):
    env = compose["x-app"]["environment"]
    fields = set(Settings.model_fields)
    for key in env:
        assert key.startswith("POSETRELLIS_") and key.removeprefix("POSETRELLIS_").lower() in fields, key
    assert env["POSETRELLIS_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert env["POSETRELLIS_BROKER_URL"].startswith("redis://")


def test_dockerfile_installs_the_project_and_its_debian_packages():
    text = (REPO / "Dockerfile").read_text()
    makefile = (REPO / "Makefile").read_text()
    apt = next(line for line in makefile.splitlines() if line.startswith("APT_PACKAGES"))
    for pkg in shlex.split(apt.split(":=", 1)[1]):
        assert pkg in text, pkg
    assert "pip install" in text and "COPY migrations" in text
