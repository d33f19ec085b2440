"""The API under schemathesis: cases generated from its own OpenAPI schema, as an admin, must never
answer 500 and must answer what the schema says."""

from __future__ import annotations

import sys

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import positive_data_acceptance

from tests.service.conftest import client_for, make_settings, small_video, upload  # noqa: F401 (fixtures)

MAX_EXAMPLES = 25  # per operation
# Excluded: "a schema-valid request is accepted". An upload is valid by its schema with any bytes
# as the file, but only a decodable video is accepted, by design (422 with the reason).
# The 3D view of an existing episode answers its documented 503 here, where the service runs
# without the viewer; that answer is still checked against the schema.
RUNS_WITHOUT_THE_VIEWER = "/api/v1/episodes/{episode_id}/view3d"


@pytest.fixture
def service(client_for, tmp_path, small_video):
    """An app with one uploaded video (so ids 1 exist) and an admin token."""
    from api.auth import create_token
    from api.db import session_scope

    app_settings = make_settings(tmp_path / "data", max_upload_mb=1)
    client = client_for(app_settings)
    with session_scope(app_settings.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'admin', 'fuzzer')}"}
    assert upload(client, headers, small_video, episodes="[[0, 6], [6, 12]]").status_code == 201
    return client.app, headers


def test_generated_requests_never_fail_the_server_or_the_schema(service):
    app, headers = service
    api = schemathesis.openapi.from_asgi("/openapi.json", app)
    cases, operations = 0, 0
    for result in api.get_all_operations():
        operation = result.ok()
        operations += 1

        excluded = [positive_data_acceptance] + ([not_a_server_error] if operation.path == RUNS_WITHOUT_THE_VIEWER else [])

        @given(operation.as_strategy())
        @settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def call(case):
            nonlocal cases
            cases += 1
            case.call_and_validate(headers=headers, excluded_checks=excluded)

        call()
    print(f"\nschemathesis: {cases} cases over {operations} operations", file=sys.__stdout__)
    assert operations >= 20
