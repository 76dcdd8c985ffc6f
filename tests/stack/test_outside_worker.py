"""The contract suffices: a pose worker written from schemas/scoring.md alone, in plain numpy
(tests/stack/outside_worker.py, importing nothing of cotransport), as the only worker of a
stack, gives the C_total of the in-process engine, and the planner finds no fault in it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cotransport.apps.stack import Stack, local_stack
from cotransport.numerics.kinematics import MODEL_PATH

from .helpers import Planner, in_process_cost

TESTS = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with local_stack(tmp_path_factory.mktemp("outside") / "logs", workers=0) as running:
        running.start(
            "outside", "stack.outside_worker", "--connect", running.endpoint, "--id", "outside",
            "--model", str(MODEL_PATH), connect=False, env={"PYTHONPATH": str(TESTS)},
        )  # fmt: skip
        running.wait_ready()
        yield running


@pytest.mark.parametrize(
    "spec",
    [
        {"trajectory": "A", "variant": "PO-HU", "n_points": 120},
        {
            "trajectory": "B",
            "variant": "PO-HU",
            "n_points": 120,
            "score_error": "current",
            "sampling": "random",
            "kappa": 2.5,
            "Q": 500.0,
            "trial": 3,
        },
        {"trajectory": "B", "variant": "PO-NHU", "n_points": 80, "horizon": 3},
        {"trajectory": "A", "variant": "PO-HU", "n_points": 60, "reference": "predicted"},
    ],
    ids=["A", "B-current-random", "B-NHU", "A-predicted"],
)
def test_an_outside_worker_gives_the_same_numbers(stack: Stack, spec: dict[str, Any]) -> None:
    planner = Planner(stack.endpoint, patient=True)
    try:
        assert planner.pool.wait_for(1, 60.0), "the outside worker did not join"
        result = planner.run(**spec)
        stats = planner.pool.stats["outside"]
    finally:
        planner.close()
    expected = in_process_cost(spec)
    print(f"{spec}: C_total {result.cost_total!r}, in process {expected!r}")
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    assert not stats.faulty, stats.faulty  # every check of its costs agreed
    sets = [r for r in result.records if sum(r["sources"].values()) > 1]
    assert sets
    assert all(set(r["sources"]) == {"outside"} for r in sets)
