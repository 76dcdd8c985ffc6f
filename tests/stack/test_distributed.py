"""The distributed stack as processes: same numbers as in process, faults, several robots."""

from __future__ import annotations

import signal
import threading
import time
import uuid
from collections import Counter
from typing import Any

import pytest

from cotransport.apps.stack import Stack
from cotransport.numerics.planning import LOCAL, Variant
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec

from .helpers import KIN, PATIENT, Background, Hold, Planner, in_process_cost, wait_until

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
def test_same_numbers_as_in_process(patient_planner: Planner, spec: dict[str, Any]) -> None:
    result = patient_planner.run(**spec)
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    # the pool did the work: every set of candidates was scored by the workers (a set of
    # θ₀ alone, pPO-HU's between its pose optimizations, is the planner's: its u*(0) is
    # needed anyway)
    sets = [r for r in result.records if sum(r["sources"].values()) > 1]
    assert sets
    assert all("local" not in r["sources"] for r in sets)
    print(f"{result.deadline_misses} of {result.steps} steps planned in more than τ")


def test_a_lookahead_is_scored_by_the_workers(patient_planner: Planner) -> None:
    """The named look-ahead (guarded's candidates over sequences of 3 pose changes): each
    further level of a step's tree is one request to the pool, and the planner scores again
    only the sequences it keeps. C_total as in process."""
    spec: dict[str, Any] = {
        "trajectory": "B",
        "variant": "PO-HU",
        "design": "lookahead",
        "trial": 2,
        **SHORT,
    }
    result = patient_planner.run(**spec)
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    scored: Counter[str] = Counter()
    for record in result.records:
        scored.update(record["sources"])
    by_workers = sum(n for who, n in scored.items() if who != LOCAL)
    # a step: 12 candidates, then 2 levels of 4 kept sequences × 12 go out; the 4 kept at
    # each of the first two levels are scored here
    steps = len(result.records)
    assert (by_workers, scored[LOCAL]) == (108 * steps, 8 * steps)
    print(f"{result.deadline_misses} of {result.steps} steps planned in more than τ")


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
    """A worker killed while the run goes on (paced at 20 ms a step, so that it is still
    going whatever the machine's speed): no step is lost, its share is redone here, it is
    never asked again, and the numbers do not change."""
    stack.start("victim", "cotransport.services.pose_worker", "--id", "victim")
    assert planner.pool.wait_for(3, 30.0)
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 4, "n_points": 300}
    pace = Hold(at=0, each_s=0.02)
    runner = Background(planner.run, on_step=pace, **spec)
    try:
        victim = planner.pool.stats["victim"]
        assert wait_until(lambda: victim.served >= 5, 60.0), "the victim was never asked"
        killed_at = pace.step
        stack.kill("victim", signal.SIGKILL)
        assert wait_until(lambda: "victim" not in planner.pool.live(), 30.0)
    finally:
        pace.release()
        runner.join(120)
    assert runner.error is None, runner.error
    result = runner.result
    assert result.steps == 299
    records = result.records
    assert any("victim" in r["sources"] for r in records[: killed_at + 1])  # it did work
    # ...and none once dead (a reply already on its way at the kill may still count)
    assert not any("victim" in r["sources"] for r in records[killed_at + 2 :])
    # who scored a candidate never changes the numbers
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected


def test_router_restart(stack: Stack, planner: Planner) -> None:
    """The router killed 20 steps in and restarted a second later (the run paced at 20 ms a
    step, so that the outage falls inside it): the run goes on with the same numbers."""
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 5, "n_points": 250}
    pace = Hold(at=0, each_s=0.02)
    runner = Background(planner.run, on_step=pace, **spec)
    try:
        assert wait_until(lambda: pace.step >= 20, 60.0)
        stack.kill("router", signal.SIGKILL)
        time.sleep(1.0)  # the outage
        stack.start("router", "cotransport.apps.router", "--listen", stack.endpoint, connect=False)
    finally:
        runner.join(180)
    assert runner.error is None, f"the run did not survive the router restart: {runner.error}"
    result = runner.result
    assert result.steps == 249
    expected = in_process_cost(spec)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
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
    patient = WorkerPool(planner.session, planner.contract, KIN, **PATIENT)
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
        # 100 lanes: 1,200 candidates a step, over what may stay here (LOCAL_AT_MOST); a pool
        # that waits for every reply, so that a share late on a loaded machine (scored here)
        # does not hide where the rule sent it
        assert patient.wait_for(2, 30.0)
        lanes = [Lane(Variant.PO_HU, k) for k in range(100)]
        many = run_batch(
            planner.session, planner.contract, spec, lanes, "fetch0", uuid.uuid4().hex, patient,
            KIN,
        )  # fmt: skip
        assert all(LOCAL not in step and step for step in many.sources)
        assert patient.kept_local == 0
    finally:
        pool.close()
        patient.close()
