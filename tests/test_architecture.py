"""The one-way doors of STYLE.md: pure compute in services/ imports no web, queue or database layer."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PURE = sorted(
    [
        "services.threads",
        "services.validation",
        *(
            p.relative_to(REPO).with_suffix("").as_posix().replace("/", ".")
            for pkg in (
                "geometry",
                "body",
                "render",
                "io",
                "calibration",
                "preprocess",
                "hypotheses",
                "motion",
                "scene",
                "pipeline",
                "verify",
                "temporal",
            )
            for p in (REPO / "services" / pkg).rglob("*.py")
        ),
    ]
)
FORBIDDEN = (
    "sqlalchemy",
    "celery",
    "fastapi",
    "redis",
    "kombu",
    "starlette",
    "alembic",
    "services.settings",
    "services.persistence",
    "workers",
    "api",
    "services.bench",
    "services.cli",
)


@pytest.mark.parametrize("module", PURE)
def test_pure_compute_imports_no_service_layer(module):
    code = (
        f"import sys, importlib; importlib.import_module({module!r}); "
        f"bad = sorted(m for m in sys.modules if any(m == f or m.startswith(f + '.') for f in {FORBIDDEN!r})); "
        "print(','.join(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert done.stdout.strip() == "", f"{module} pulls in {done.stdout.strip()}"


def test_the_pure_module_list_is_not_empty():
    assert "services.geometry.camera" in PURE and "services.body.model" in PURE
