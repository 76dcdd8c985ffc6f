"""A real local stack for the service tests: router, sim, predictor, pose workers."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from cotransport.apps.stack import Stack, local_stack

from .helpers import Planner


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    with local_stack(tmp_path / "logs", workers=2) as running:
        yield running


@pytest.fixture
def planner(stack: Stack) -> Iterator[Planner]:
    p = Planner(stack.endpoint)
    assert p.pool.wait_for(2, 30.0), "pose workers did not come up"
    yield p
    p.close()


@pytest.fixture
def patient_planner(stack: Stack) -> Iterator[Planner]:
    """A planner that waits for every worker's reply (helpers.PATIENT)."""
    p = Planner(stack.endpoint, patient=True)
    assert p.pool.wait_for(2, 30.0), "pose workers did not come up"
    yield p
    p.close()
