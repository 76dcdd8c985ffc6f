"""End to end: the planner drives the sim and, unchanged, the fake Fetch through the bridge.

One test function, parametrized over the robot side: ``sim`` is the simulator service,
``fetch`` is the bridge process in front of the fake Fetch on a real rosmaster. The planner
(``execute_run`` over a pose-worker pool), the predictor and the messages are the same; the
robots differ (the fake Fetch has acceleration limits and a trajectory-following arm), so
the test asserts tracking quality on both, not equal numbers.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

from cotransport.apps.stack import local_stack

from .bridge_helpers import PlannerClient
from .conftest import BridgeStarter

N_POINTS = 120
WORKERS = 2
# The slalom (0.18 m/s), the pace for a first run on a robot. EE position error bounds
# (m). The sim tracks it to about 2 cm RMS (the human's
# disturbance, q = 0.4). The fake Fetch's base reaches a commanded speed at 0.75 m/s² only,
# which the MPC does not model, and it keeps moving while the planner plans: 3 to 4 cm RMS
# on an idle machine (2 cm when the fake's acceleration is unlimited), up to 9 cm when the
# machine is so loaded that the planner and the fake's control loop run late. A frame or
# sign error, or a base that does not move, costs tens of centimetres to metres.
RMS_BOUND_M = {"sim": 0.04, "fetch": 0.12}
MAX_BOUND_M = {"sim": 0.10, "fetch": 0.35}


class RobotSide(NamedTuple):
    name: str
    endpoint: str


@pytest.fixture(params=["sim", "fetch"])
def robot_side(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[RobotSide]:
    """The stack of one robot side: router, predictor, pose workers, and sim or bridge."""
    if request.param == "sim":
        with local_stack(tmp_path / "stack", workers=WORKERS) as stack:
            yield RobotSide("sim", stack.endpoint)
        return
    start: BridgeStarter = request.getfixturevalue("start_bridge")
    yield RobotSide("fetch", start(workers=WORKERS, services=("predictor",)).endpoint)


@pytest.fixture
def planner(robot_side: RobotSide) -> Iterator[PlannerClient]:
    client = PlannerClient(robot_side.endpoint)
    assert client.pool.wait_for(WORKERS, 30.0), "pose workers did not come up"
    yield client
    client.close()


def test_planner_tracks_the_slalom(robot_side: RobotSide, planner: PlannerClient) -> None:
    """Lockstep: every step's command is executed for τ, then the state is measured."""
    run_id, result = planner.run(trajectory="slalom", variant="PO-HU", q=0.4, n_points=N_POINTS)
    assert result.steps == N_POINTS - 1
    tracking = planner.tracking(run_id, N_POINTS)
    print(f"{robot_side.name} lockstep: {tracking}, C_total {result.cost_total:.1f}")
    # The team walks off: the base carried the EE along (A walks 1.9 m in 12 s).
    assert tracking.base_travel_m > 1.5
    assert tracking.rms_m < RMS_BOUND_M[robot_side.name]
    assert tracking.max_m < MAX_BOUND_M[robot_side.name]
    # What the robot side reports having executed is what the planner sent, clipped.
    for t, record in enumerate(result.records):
        executed = planner.states[(run_id, t + 1)]["u_executed"]
        assert executed == pytest.approx(record["u"], abs=1e-9), t


#: The fake Fetch's base as an actuator model (its controller's wheels and accelerations;
#: lockstep measures after the period, so no latency; its arm has no acceleration limit).
FAKE_FETCH_BASE = {"wheel_speed": 17.4 * 0.0605, "acceleration": [0.75, 3.0] + [1000.0] * 7}


def test_a_planner_that_knows_the_actuators(robot_side: RobotSide, planner: PlannerClient) -> None:
    """With the base's accelerations in the run's actuators, the planner sends commands the
    fake Fetch can follow (and the robot side executes them as sent)."""
    run_id, result = planner.run(
        trajectory="slalom", variant="PO-HU", q=0.4, n_points=N_POINTS, actuators=FAKE_FETCH_BASE
    )
    assert result.steps == N_POINTS - 1
    tracking = planner.tracking(run_id, N_POINTS)
    print(f"{robot_side.name} lockstep, base accelerations known: {tracking}")
    assert tracking.base_travel_m > 1.5
    assert tracking.rms_m < RMS_BOUND_M[robot_side.name]
    for t, record in enumerate(result.records):
        executed = planner.states[(run_id, t + 1)]["u_executed"]
        assert executed == pytest.approx(record["u"], abs=1e-9), t
        if t:  # within 0.75 m/s² of the one before
            before = planner.states[(run_id, t)]["u_executed"]
            assert abs(executed[0] - before[0]) <= 0.075 + 1e-9, t


def test_realtime_clock(robot_side: RobotSide, planner: PlannerClient) -> None:
    """Realtime: a 10 Hz clock; a step whose command came late runs with the robot stopped."""
    n_points = 40
    started = time.monotonic()
    run_id, result = planner.run(
        trajectory="slalom", variant="PO-HU", n_points=n_points, clock="realtime"
    )
    elapsed_s = time.monotonic() - started
    assert result.steps == n_points - 1
    assert elapsed_s > 0.1 * (n_points - 2)  # paced by the clock, not by the planner
    tracking = planner.tracking(run_id, n_points)
    missed = 0
    for t, record in enumerate(result.records):
        executed = planner.states[(run_id, t + 1)]["u_executed"]
        if executed == [0.0] * 9:
            missed += 1  # the command missed its period
        else:
            assert executed == pytest.approx(record["u"], abs=1e-9), t
    print(f"{robot_side.name} realtime: {tracking}, {missed} missed steps")
    assert missed < (n_points - 1) // 2
    if missed == 0:  # a starved machine misses periods, and the robot stops in them
        assert tracking.base_travel_m > 0.3  # the slalom walks 0.5 m in 4 s
        assert tracking.rms_m < RMS_BOUND_M[robot_side.name]
        assert tracking.max_m < MAX_BOUND_M[robot_side.name]
