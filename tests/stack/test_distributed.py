"""The distributed stack as processes: same numbers as in process, faults, several robots."""

from __future__ import annotations

import signal
import threading
import time
import uuid
from typing import Any

import pytest

from cotransport.apps.stack import Stack
from cotransport.numerics.planning import LOCAL, Variant
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec

from .helpers import KIN, Planner, in_process_cost, wait_until

SHORT = {"n_points": 150}


@pytest.mark.parametrize(
    "spec",
    [
        {"trajectory": "A", "variant": "PO-HU", "q": 0.4, "trial": 0, **SHORT},
        {"trajectory": "B", "variant": "pPO-HU", "q": 0.7, "trial": 3, "Q": 500.0, **SHORT},
        {"trajectory": "B", "variant": "PO-NHU", "horizon": 3, "seed": 9, **SHORT},
        {"trajectory": "A", "variant": "PO-HU", "backend": "mujoco", "n_points": 60},
    ],
)
def test_same_numbers_as_in_process(planner: Planner, spec: dict[str, Any]) -> None:
    result = planner.run(**spec)
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    assert result.deadline_misses == 0
    # the pool did the work (a part late past its deadline on a busy machine is scored in the
    # planner); a set of θ₀ alone (pPO-HU between its pose optimizations) is the planner's,
    # its u*(0) needed anyway
    sets = [r for r in result.records if sum(r["sources"].values()) > 1]
    assert sets
    assert sum("local" not in r["sources"] for r in sets) >= 0.5 * len(sets)


def test_full_trajectory_through_the_stack(planner: Planner) -> None:
    spec: dict[str, Any] = {"trajectory": "B", "variant": "PO-HU", "q": 0.4}
    result = planner.run(**spec)
    assert result.steps == 499
    assert abs(result.cost_total - in_process_cost(spec)) <= 1e-9 * result.cost_total


def test_several_robots_at_once(planner: Planner) -> None:
    specs: dict[str, dict[str, Any]] = {
        "fetch0": {"trajectory": "A", "variant": "PO-HU", "trial": 1, **SHORT},
        "fetch1": {"trajectory": "B", "variant": "NPO-HU", "trial": 2, **SHORT},
    }
    results: dict[str, float] = {}

    def go(robot: str) -> None:
        results[robot] = planner.run(robot=robot, **specs[robot]).cost_total

    threads = [threading.Thread(target=go, args=(r,)) for r in specs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    for robot, spec in specs.items():
        assert abs(results[robot] - in_process_cost(spec)) <= 1e-9 * results[robot]


def test_kill_9_of_a_worker_mid_run(stack: Stack, planner: Planner) -> None:
    stack.start("victim", "cotransport.services.pose_worker", "--id", "victim")
    assert planner.pool.wait_for(3, 30.0)
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 4, "n_points": 300}
    outcome: dict[str, object] = {}
    runner = threading.Thread(target=lambda: outcome.update(result=planner.run(**spec)))
    runner.start()
    time.sleep(0.6)  # well inside the run
    stack.kill("victim", signal.SIGKILL)
    runner.join(120)
    result = outcome["result"]
    assert result.steps == 299  # type: ignore[attr-defined]
    records = result.records  # type: ignore[attr-defined]
    assert all(r["deadline_met"] for r in records)  # no step missed its deadline
    assert any("victim" in r["sources"] for r in records)  # it did work before dying
    assert "victim" not in records[-1]["sources"]  # and none after
    assert "victim" not in planner.pool.live()
    # who scored a candidate never changes the numbers
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected  # type: ignore[attr-defined]


def test_router_restart(stack: Stack, planner: Planner) -> None:
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 5, "n_points": 250}
    outcome: dict[str, object] = {}
    runner = threading.Thread(target=lambda: outcome.update(result=planner.run(**spec)))
    runner.start()
    time.sleep(0.5)
    stack.kill("router", signal.SIGKILL)
    time.sleep(1.0)
    stack.start("router", "cotransport.apps.router", "--listen", stack.endpoint, connect=False)
    runner.join(180)
    assert "result" in outcome, "the run did not survive the router restart"
    result = outcome["result"]
    assert result.steps == 249  # type: ignore[attr-defined]
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected  # type: ignore[attr-defined]
    assert wait_until(lambda: len(planner.pool.live()) == 2, 30.0)  # workers are back


def test_realtime_clock(planner: Planner) -> None:
    """10 Hz wall clock: the planner keeps up with every step."""
    started = time.monotonic()
    result = planner.run(trajectory="A", variant="PO-HU", clock="realtime", n_points=25)
    elapsed = time.monotonic() - started
    assert result.steps == 24
    assert elapsed > 2.0  # paced by the clock, not by the planner
    assert all(r["deadline_met"] for r in result.records)
    expected = in_process_cost({"trajectory": "A", "variant": "PO-HU", "n_points": 25})
    assert abs(result.cost_total - expected) <= 1e-9 * expected


def test_one_robot_is_scored_here_and_many_by_the_workers(planner: Planner) -> None:
    """By default (``local_choice``) a call the planner scores faster than a worker's round
    trip stays in the planner; an experiment's step of 100 lanes goes to the workers."""
    pool = WorkerPool(planner.session, planner.contract, KIN)
    try:
        assert pool.wait_for(2, 30.0)
        spec = RunSpec(algorithms=["PO-HU"], n_points=40)
        one = run_batch(
            planner.session, planner.contract, spec, [Lane(Variant.PO_HU, 0)], "fetch0",
            uuid.uuid4().hex, pool, KIN,
        )  # fmt: skip
        assert all(set(step) == {LOCAL} for step in one.sources)
        assert pool.kept_local == 39
        expected = in_process_cost({"variant": "PO-HU", "n_points": 40})
        assert abs(one.cost_total[0] - expected) <= 1e-9 * expected
        lanes = [Lane(Variant.PO_HU, k) for k in range(100)]
        many = run_batch(
            planner.session, planner.contract, spec, lanes, "fetch0", uuid.uuid4().hex, pool, KIN
        )
        by_workers = [set(step) - {LOCAL} for step in many.sources]
        assert sum(bool(w) for w in by_workers) >= 0.9 * len(by_workers)
        assert pool.kept_local - 39 <= 0.1 * len(many.sources)
    finally:
        pool.close()
