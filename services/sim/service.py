"""Simulator service: robots (MuJoCo or exact kinematics) and the human, over Zenoh.

Exposes exactly the keys of the Fetch bridge, for any number of robots namespaced by key:
a run is set up by a get on ``cotransport/<robot>/robot/setup``; the service then publishes
``cotransport/<robot>/state`` and ``cotransport/<robot>/human`` for step 0, and advances on
commands from ``cotransport/<robot>/command``:

* ``lockstep``: each step's command advances the robot one period at once (experiments run
  as fast as the planner);
* ``realtime``: a 10 Hz wall clock advances the robot; a step whose command has not arrived
  runs with the robot stopped (the robot-side watchdog), and is counted as missed.

The human is simulated as the paper models it: the realized reference r = r̃ + D·cumsum(ϖ)
of the run's trajectory, drawn from the run's seed and trial.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.backends import Backend, make_backend
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.setup import RunSetup, answer_setup
from cotransport.runtime.zenoh_config import control_publisher
from cotransport.spec import Clock
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.sim")

SERVICE = "sim"


@dataclass
class SimRun:
    """One robot's run: its backend, the human's path, the current step."""

    setup: RunSetup
    backend: Backend
    human_path: FloatArray  # (T, 6) realized reference r(t)
    base_xy: FloatArray
    theta: FloatArray
    step: int = 0
    u_executed: FloatArray = field(default_factory=lambda: np.zeros(9))
    pending: FloatArray | None = None  # realtime: the command received for `step`
    missed: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def finished(self) -> bool:
        return self.step >= len(self.human_path) - 1


class Simulator:
    """All simulated robots of this process, and their Zenoh endpoints."""

    def __init__(self, session: zenoh.Session, contract: Contract | None = None) -> None:
        self.session = session
        self.contract = contract or Contract()
        self.kinematics = FetchKinematics()
        self.runs: dict[str, SimRun] = {}
        self._publishers: dict[str, tuple[zenoh.Publisher, zenoh.Publisher]] = {}
        self._lock = threading.Lock()
        self._entities: list[zenoh.Queryable[None] | zenoh.Subscriber[None]] = [
            session.declare_queryable(keys.robot_setup("*"), self._on_setup),
            session.declare_subscriber(keys.command("*"), self._on_command),
        ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()

    # ------------------------------------------------------------------ setup

    def _on_setup(self, query: zenoh.Query) -> None:
        answer_setup(
            query,
            self.contract,
            SERVICE,
            keys.robot_setup,
            lambda setup: {"n_points": len(self._start(setup).human_path)},
        )

    def _start(self, setup: RunSetup) -> SimRun:
        robot = setup.robot
        theta0 = np.array(CARRY_POSTURE)
        backend = make_backend(setup.spec.backend, self.kinematics, 0.1)
        base_xy, theta = np.zeros((1, 2)), theta0[None]
        backend.reset(base_xy, theta)
        run = SimRun(
            setup, backend, setup.spec.human_path(setup.trial, self.kinematics), base_xy, theta
        )
        with self._lock:
            old = self.runs.get(robot)
            if old is not None:
                old.step = len(old.human_path)  # stops the old run's clock
            self.runs[robot] = run
            if robot not in self._publishers:
                self._publishers[robot] = (
                    control_publisher(self.session, keys.state(robot)),
                    control_publisher(self.session, keys.human(robot)),
                )
        log.info(
            "robot %s: run %s (%s, %s clock)",
            robot,
            setup.run_id,
            setup.spec.backend,
            setup.spec.clock,
        )
        self._publish(robot, run)
        if setup.spec.clock is Clock.REALTIME:
            threading.Thread(target=self._clock, args=(robot, run), daemon=True).start()
        return run

    # ------------------------------------------------------------------ stepping

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            message = self.contract.decode("command", sample.payload.to_bytes())
            robot = message["robot"]
            if str(sample.key_expr) != keys.command(robot):
                raise BadMessage("command", "robot", "does not match the key")
            run = self.runs.get(robot)
            if run is None or message["run_id"] != run.setup.run_id:
                raise BadMessage("command", "run_id", "no such run on this robot")
        except BadMessage as exc:
            log.warning("%s (rejected so far: %d)", exc, self.contract.rejected["command"])
            return
        with run.lock:
            if message["step"] == run.step - 1:  # a planner that missed our state asks again
                self._publish(robot, run)
                return
            if message["step"] != run.step or run.finished:
                log.warning(
                    "robot %s: command for step %d at step %d", robot, message["step"], run.step
                )
                return
            u = np.asarray(message["u"], dtype=np.float64)
            if run.setup.spec.clock is Clock.REALTIME:
                run.pending = u
                return
            self._advance(robot, run, u)

    def _advance(self, robot: str, run: SimRun, u: FloatArray) -> None:
        run.base_xy, run.theta, executed = run.backend.step(u[None])
        run.u_executed = executed[0]
        run.step += 1
        self._publish(robot, run)

    def _clock(self, robot: str, run: SimRun) -> None:
        """Realtime: one step per period on the wall clock; no command, no motion."""
        period = 0.1
        tick = time.monotonic()
        while not run.finished:
            tick += period
            time.sleep(max(0.0, tick - time.monotonic()))
            with run.lock:
                if run.finished or self.runs.get(robot) is not run:
                    return
                u, run.pending = run.pending, None
                if u is None:
                    run.missed += 1
                    u = np.zeros(9)
                self._advance(robot, run, u)

    def _publish(self, robot: str, run: SimRun) -> None:
        stamp = time.time_ns()
        head = {"robot": robot, "run_id": run.setup.run_id, "step": run.step, "stamp_ns": stamp}
        ee = self.kinematics.ee_pose(run.base_xy, run.theta)[0]
        state = {
            **head,
            "base_xy": run.base_xy[0].tolist(),
            "theta": run.theta[0].tolist(),
            "ee_pose": ee.tolist(),
            "u_executed": run.u_executed.tolist(),
        }
        human = {**head, "pose": run.human_path[run.step].tolist()}
        state_pub, human_pub = self._publishers[robot]
        human_pub.put(self.contract.encode("human_observation", human))
        state_pub.put(self.contract.encode("robot_state", state))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-sim", description=__doc__)
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(zenoh_config.from_args(args), "simulator", Simulator)
