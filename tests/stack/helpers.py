"""Helpers of the service tests: a planner session of the test's own, the in-process reference."""

from __future__ import annotations

import time
from typing import Any

import zenoh

from cotransport.apps.experiments import run_trials
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import LocalScorer
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.services.planner.runs import RunResult, execute_run, trial_run
from cotransport.wire.messages import Contract

KIN = FetchKinematics()


class Planner:
    """The test's own planner process side: a session, a pool, runs."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        self.pool = WorkerPool(self.session, self.contract, LocalScorer(KIN))

    def run(self, robot: str = "fetch0", **spec: Any) -> RunResult:
        return execute_run(
            self.session, self.contract, trial_run(robot, **spec), self.pool, KIN,
            message_timeout_s=30.0, sources=lambda: self.pool.last_sources,
        )  # fmt: skip

    def close(self) -> None:
        self.pool.close()
        self.session.close()


def in_process_cost(spec: dict[str, Any]) -> float:
    """C_total of the same trial by the in-process engine."""
    run = trial_run("x", **spec)
    return float(run_trials(run.spec, run.variant, [run.trial], kinematics=KIN).cost_total[0])


def wait_until(predicate: object, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False
