"""The OpenAPI document is complete, and schemathesis, fed with it, finds no server error.

These tests use an API in front of a bare router (no sim, no predictor, no worker): the runs
the fuzzer submits fail at setup within a second instead of moving a simulated robot.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.configuration import set_hypothesis_home_dir
from hypothesis.errors import Unsatisfiable
from schemathesis import APIOperation, Case, GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from cotransport.apps.stack import Stack, local_stack
from cotransport.spec import RunSpec

from .helpers import ApiServer

#: Examples per operation and generation mode: enough to hit every field's edges, and the
#: whole property-based run stays within seconds.
MAX_EXAMPLES = 25


@pytest.fixture(scope="module")
def bare_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with local_stack(tmp_path_factory.mktemp("bare") / "logs", workers=0, services=()) as s:
        yield s


@pytest.fixture(scope="module")
def bare_api(bare_stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ApiServer]:
    data = tmp_path_factory.mktemp("bare-api")
    env = {"COTRANSPORT_SETUP_TIMEOUT_S": "0.5", "COTRANSPORT_MAX_QUEUED_RUNS": "3"}
    server = ApiServer(bare_stack.endpoint, data, data / "api.log", env=env)
    server.wait_ready()
    yield server
    server.stop()


def test_openapi_document_is_complete(bare_api: ApiServer) -> None:
    document = bare_api.client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    fields = schemas["RunCreate"]["properties"]
    assert len(fields) == len(RunSpec.model_fields) + 3  # the run and where it runs
    for name, field in fields.items():
        assert field.get("description"), f"RunCreate.{name} has no description"
        numeric = [s for s in field.get("anyOf", [field]) if s.get("type") in ("number", "integer")]
        for schema in numeric:  # every number has its limits
            assert "minimum" in schema or "exclusiveMinimum" in schema, name
            assert "maximum" in schema or "exclusiveMaximum" in schema, name
    matrix = next(s for s in fields["Q"]["anyOf"] if s.get("type") == "array")
    assert (matrix["minItems"], matrix["maxItems"]) == (6, 6)
    for model, schema in schemas.items():
        for name, field in schema.get("properties", {}).items():
            if model not in ("HTTPValidationError", "ValidationError"):  # FastAPI's own
                assert field.get("description"), f"{model}.{name} has no description"
    operations = {
        (method.upper(), path): op
        for path, item in document["paths"].items()
        for method, op in item.items()
    }
    assert set(operations) == {
        ("GET", "/healthz"),
        ("POST", "/runs"),
        ("GET", "/runs"),
        ("GET", "/runs/{run_id}"),
        ("POST", "/runs/{run_id}/cancel"),
        ("GET", "/runs/{run_id}/events"),
        ("GET", "/runs/{run_id}/artifacts"),
        ("GET", "/runs/{run_id}/artifacts/{name}"),
        ("GET", "/workers"),
        ("GET", "/sims"),
        ("POST", "/experiments"),
        ("GET", "/experiments"),
        ("GET", "/experiments/{run_id}"),
        ("POST", "/experiments/{run_id}/cancel"),
        ("GET", "/experiments/{run_id}/events"),
        ("GET", "/experiments/{run_id}/artifacts/{name}"),
    }
    for key, op in operations.items():
        assert op.get("summary"), key
        if key != ("GET", "/healthz"):
            assert "401" in op["responses"], key
            assert op.get("security"), key
    assert "404" in operations[("GET", "/runs/{run_id}")]["responses"]
    assert "409" in operations[("POST", "/runs/{run_id}/cancel")]["responses"]
    assert "429" in operations[("POST", "/runs")]["responses"]
    events = operations[("GET", "/runs/{run_id}/events")]["responses"]["200"]["content"]
    assert "text/event-stream" in events
    assert "securitySchemes" in document["components"]


CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]


def fuzz(
    operation: APIOperation[Any, Any, Any, Any],
    mode: GenerationMode,
    base_url: str,
    calls: Counter[str],
) -> None:
    """Call one operation with MAX_EXAMPLES generated requests and check every answer."""

    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        database=None,  # nothing written into the work tree
        derandomize=True,  # the same examples on every run: CI is reproducible
        suppress_health_check=list(HealthCheck),
    )
    @given(case=operation.as_strategy(generation_mode=mode))
    def check(case: Case[Any]) -> None:
        case.call_and_validate(base_url=base_url, checks=CHECKS, timeout=30)
        calls[f"{operation.label} ({mode.value})"] += 1

    try:
        check()
    except Unsatisfiable:
        if mode is GenerationMode.POSITIVE:
            raise  # (an operation without parameters has no invalid request to make)


@pytest.fixture
def hypothesis_home(tmp_path: Path) -> Iterator[None]:
    """Hypothesis keeps its caches in the test's directory, not in the work tree."""
    set_hypothesis_home_dir(tmp_path / "hypothesis")
    yield
    set_hypothesis_home_dir(None)


@pytest.mark.timeout(300)
@pytest.mark.usefixtures("hypothesis_home")
def test_schemathesis_finds_no_server_error(bare_api: ApiServer) -> None:
    schema = schemathesis.openapi.from_url(f"{bare_api.base_url}/openapi.json")
    operations = [r.ok() for r in schema.get_all_operations() if isinstance(r, Ok)]
    assert len(operations) == 16
    calls: Counter[str] = Counter()
    for operation in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            fuzz(operation, mode, bare_api.base_url, calls)
    assert {label.rsplit(" (", 1)[0] for label in calls} == {op.label for op in operations}
    assert bare_api.client.get("/healthz").status_code == 200


def test_real_robot_run_without_a_bridge_fails_safely(bare_api: ApiServer) -> None:
    """Confirmed, on the wall clock, a Fetch run is accepted; with no bridge serving the
    robot's keys, it fails at setup: nothing ever moves."""
    idle = bare_api.client.get("/healthz").json()
    while idle["queued"] or idle["running"]:  # what the fuzzer queued fails within a second
        time.sleep(0.2)
        idle = bare_api.client.get("/healthz").json()
    response = bare_api.client.post(
        "/runs",
        json={"target": "fetch", "clock": "realtime", "confirm_real_robot": True, "n_points": 2},
    )
    assert response.status_code == 202, response.text
    assert response.json()["robot"] == "fetch"
    run = bare_api.wait(response.json()["id"], timeout_s=60)
    assert run["state"] == "failed"
    assert "setup" in run["error"]
    assert "cotransport/fetch/" in run["error"]
