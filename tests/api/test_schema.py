"""Schemathesis against the OpenAPI schema, on the real PostgreSQL: no generated request gets a 5xx
(a bounded number of examples per operation)."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from api.app import create_app
from tests.api.conftest import new_user

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def app(pg_settings):
    return create_app(pg_settings)


@pytest.fixture(scope="module")
def auth(pg_settings):
    return new_user(pg_settings)


def test_no_request_gets_a_server_error(app, auth):
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 10
    statuses: list[int] = []
    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case):
            # the generated Authorization header (any string) is replaced by a real token
            case.headers = {k: v for k, v in (case.headers or {}).items() if k.lower() != "authorization"}
            response = case.call_and_validate(headers=auth, checks=[not_a_server_error])
            statuses.append(response.status_code)

        check()
    assert 401 not in statuses and any(200 <= s < 300 for s in statuses), sorted(set(statuses))


def test_every_answer_is_a_typed_model_in_the_schema(app):
    doc = app.openapi()
    assert all(path.startswith("/v1/") for path in doc["paths"])
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            for code, response in op["responses"].items():
                if code == "204":
                    continue
                if set(response["content"]) == {"image/png"}:  # the overlay images
                    assert code == "200", (method, path)
                    continue
                schema = response["content"]["application/json"]["schema"]
                assert "$ref" in schema, (method, path, code, schema)
