"""Helpers of the service tests: a planner session of the test's own, the in-process reference."""

from __future__ import annotations

import time
import uuid
from typing import Any

import numpy as np
import zenoh

from cotransport.numerics.backends import make_backend
from cotransport.numerics.closed_loop import run_closed_loop
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import LocalScorer
from cotransport.numerics.trajectories import trajectory
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.services.planner.runs import RunResult, RunSpec, execute_run
from cotransport.wire.messages import Contract

KIN = FetchKinematics()


class Planner:
    """The test's own planner process side: a session, a pool, runs."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        self.pool = WorkerPool(self.session, self.contract, LocalScorer(KIN))

    def run(self, **spec: Any) -> RunResult:
        run_spec = RunSpec(robot=str(spec.pop("robot", "fetch0")), run_id=uuid.uuid4().hex, **spec)
        return execute_run(
            self.session, self.contract, run_spec, self.pool, KIN,
            message_timeout_s=30.0, sources=lambda: self.pool.last_sources,
        )  # fmt: skip

    def close(self) -> None:
        self.pool.close()
        self.session.close()


def in_process_cost(spec: dict[str, Any]) -> float:
    """C_total of the same trial by the in-process engine."""
    run_spec = RunSpec(robot="x", run_id="x", **spec)
    config = run_spec.planner_config()
    theta0 = np.array(CARRY_POSTURE)
    r_tilde = trajectory(run_spec.trajectory, KIN.ee_pose(np.zeros(2), theta0)).poses
    r_tilde = r_tilde[: run_spec.n_points]
    rnd = trial_randomness(
        run_spec.seed, [run_spec.trial], config.weights.Sigma, len(r_tilde), run_spec.n_candidates
    )
    backend = make_backend(run_spec.backend, KIN, config.dt_s)
    return float(run_closed_loop(KIN, config, r_tilde, theta0, rnd, backend=backend).cost_total[0])


def wait_until(predicate: object, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False
