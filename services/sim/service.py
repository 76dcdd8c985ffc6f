"""Simulator service: robots (exact kinematics or MuJoCo) and the human, over Zenoh.

Serves the robot side of the protocol (:mod:`cotransport.runtime.robot_side`) on exactly
the keys of the Fetch bridge, for any number of robot namespaces and, in each run, any
number of lanes: an experiment's trials run as one batch of robots, stepped together by
one command frame per step. The backend is the run's (``spec.backend``); the human is
simulated as the paper models it, r = r̃ + D·cumsum(ϖ) of the run's trajectory, drawn from
the run's seed and each lane's trial.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.backends import Backend, make_backend
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import robot_side, zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.robot_side import RobotRun, RobotSide
from cotransport.runtime.setup import RunSetup
from cotransport.runtime.zenoh_config import Publishers
from cotransport.wire.messages import Contract

log = logging.getLogger("cotransport.sim")


class Simulator(RobotSide):
    """Simulated robots for every robot namespace: one backend batch per run."""

    def __init__(self, contract: Contract, publish: robot_side.Publish) -> None:
        super().__init__(contract, publish, FetchKinematics(), "sim")

    def _prepare(self, setup: RunSetup) -> tuple[FloatArray, FloatArray, Backend]:
        lanes = len(setup.trials)
        backend = make_backend(
            setup.spec.backend, self.kinematics, DT_S, setup.spec.actuator_model()
        )
        base_xy, theta = np.zeros((lanes, 2)), np.tile(np.array(CARRY_POSTURE), (lanes, 1))
        backend.reset(base_xy, theta)
        return base_xy, theta, backend

    def _execute(self, run: RobotRun, step: int, u: FloatArray) -> None:
        self._advance(run, *run.body.step(u))

    def _period_end(
        self, run: RobotRun, u: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        return run.body.step(u if u is not None else np.zeros((run.lanes, 9)))


class SimulatorService:
    """A :class:`Simulator` on a session."""

    def __init__(self, session: zenoh.Session) -> None:
        self.publishers = Publishers(session)
        self.sim = Simulator(Contract(), self.publishers)
        self._entities = robot_side.serve(session, self.sim)

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.sim.close()
        self.publishers.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-sim", description=__doc__)
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(zenoh_config.from_args(args), "simulator", SimulatorService)
