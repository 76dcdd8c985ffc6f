"""One real local stack (router, sim, predictor, two pose workers) for the API tests, and
the API as a real uvicorn process in front of it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from cotransport.apps.stack import Stack, local_stack

from .helpers import ApiServer


@pytest.fixture(scope="session")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with local_stack(tmp_path_factory.mktemp("api-stack") / "logs", workers=2) as running:
        yield running


@pytest.fixture(scope="module")
def api(stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ApiServer]:
    """The API, shared by a module's tests (runs queue one after the other)."""
    data = tmp_path_factory.mktemp("api-data")
    server = ApiServer(stack.endpoint, data, data / "api.log")
    server.wait_ready(workers=2)
    yield server
    server.stop()
