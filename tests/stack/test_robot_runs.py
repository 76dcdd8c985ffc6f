"""The sim lets go of a robot name's run when the run ends (its planner's last command, a
halt, a planner gone silent: at the next setup, or after a minute) and refuses a setup
larger than one holds: a robot name's memory is never kept for a next setup that may not
come."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import pytest
import zenoh

from cotransport.apps.stack import local_stack
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.services.sim.service import SimulatorService
from cotransport.spec import MAX_LANE_POINTS, RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract

from .helpers import KIN, one_trial, wait_until


class OwnSim(NamedTuple):
    """A stack whose sim runs in this process (its runs can be looked at), on a session."""

    sim: SimulatorService
    session: zenoh.Session
    contract: Contract


@pytest.fixture
def own_sim(tmp_path: Path) -> Iterator[OwnSim]:
    with (
        local_stack(tmp_path / "logs", workers=1, services=("predictor",)) as stack,
        zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session,
    ):
        sim = SimulatorService(session)
        try:
            yield OwnSim(sim, session, Contract())
        finally:
            sim.close()


def setup(own: OwnSim, robot: str, trials: list[int], spec: RunSpec) -> dict[str, Any]:
    """A run setup as a planner asks it; the sim's reply."""
    message = {"robot": robot, "run_id": f"{robot}-run", "trials": trials,
               "spec": spec.model_dump(mode="json")}  # fmt: skip
    payload = own.contract.encode("run_setup", message)
    (reply,) = list(own.session.get(keys.robot_setup(robot), payload=payload, timeout=60.0))
    assert reply.ok is not None
    answer: dict[str, Any] = own.contract.decode("setup_reply", reply.ok.payload.to_bytes())
    return answer


def test_a_run_its_planner_ended_is_forgotten(own_sim: OwnSim) -> None:
    pool = WorkerPool(own_sim.session, own_sim.contract, KIN, local_choice=False)
    try:
        assert pool.wait_for(1, 60.0)
        outcome = one_trial(own_sim.session, own_sim.contract, pool, "mem0", n_points=30)
    finally:
        pool.close()
    assert outcome.steps == 29
    # its last command frees it, just after the last state goes out to the planner
    assert wait_until(lambda: own_sim.sim.sim.run_of("mem0") is None, timeout_s=60.0)


def test_a_setup_no_planner_follows_is_forgotten(own_sim: OwnSim) -> None:
    """A batch of Table I's size set up and never commanded: once abandoned (5 s), the next
    setup, of any robot name, forgets it before it takes memory of its own."""
    assert setup(own_sim, "mem1", list(range(400)), RunSpec())["ok"]
    run = own_sim.sim.sim.run_of("mem1")
    assert run is not None
    assert run.human.shape == (400, 500, 6)
    del run
    probes = iter(range(1000))

    def next_setup_forgot_it() -> bool:
        assert setup(own_sim, f"probe{next(probes)}", [0], RunSpec(n_points=2))["ok"]
        return own_sim.sim.sim.run_of("mem1") is None

    assert wait_until(next_setup_forgot_it, timeout_s=60.0)


def test_a_setup_larger_than_one_holds_is_refused(own_sim: OwnSim) -> None:
    path = [[0.001 * i, 0.0, 0.0, 0.0, 0.0, 0.0] for i in range(2001)]
    reply = setup(own_sim, "mem2", list(range(1000)), RunSpec(path=path))
    assert not reply["ok"]
    assert "1000 lanes × 2001 points" in reply["error"]
    assert f"at most {MAX_LANE_POINTS:,}" in reply["error"]
    assert own_sim.sim.sim.run_of("mem2") is None
