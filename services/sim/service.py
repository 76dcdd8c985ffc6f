"""Simulator service: robots (exact kinematics or MuJoCo) and the human, over Zenoh.

Serves the robot side of the protocol (:mod:`cotransport.runtime.robot_side`) on exactly
the keys of the Fetch bridge, for any number of robot namespaces and, in each run, any
number of lanes: an experiment's trials run as one batch of robots, stepped together by
one command frame per step. The backend is the run's (``spec.backend``); the human is
simulated as the paper models it, r = r̃ + D·cumsum(ϖ) of the run's trajectory, drawn from
the run's seed and each lane's trial; or replayed from the run's recording; or, for a run
whose human is ``tracked``, taken live from ``cotransport/<robot>/handle`` (a tracker, or a
person at the keyboard with ``scripts/drive_handle.py``) through the same calibration and
checks as the Fetch bridge's tracker, so a lab can rehearse with a person before the robot
moves.
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.errors import ParameterError
from cotransport.numerics.backends import Backend, make_backend
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import robot_side, zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.robot_side import RobotRun, RobotSide
from cotransport.runtime.setup import RunSetup
from cotransport.runtime.tracking import Calibration, HandleTracker, TrackerLimits
from cotransport.runtime.zenoh_config import Publishers
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract, Payload

#: Robot namespaces with a handle tracker at most: when full, one whose poses stopped makes
#: room; while all are live (a sustained flood of names), a new name is refused and counted.
MAX_TRACKED_ROBOTS = 64

log = logging.getLogger("cotransport.sim")


class Simulator(RobotSide):
    """Simulated robots for every robot namespace: one backend batch per run."""

    def __init__(
        self,
        contract: Contract,
        publish: robot_side.Publish,
        calibration: Calibration | None = None,
        limits: TrackerLimits | None = None,
    ) -> None:
        super().__init__(contract, publish, FetchKinematics(), "sim")
        self.calibration = calibration or Calibration()
        self.limits = limits or TrackerLimits()
        self.trackers: dict[str, HandleTracker] = {}
        self._trackers_lock = threading.Lock()

    def handle_pose(self, payload: Payload, key: str) -> None:
        """Take a ``handle_pose`` for its robot's tracker; never raises (one larger than a
        pose can be is refused unread). The key carries no publisher's identity: anyone who
        may put it moves the simulated person (the real robot's tracker is the bridge's,
        over ROS)."""
        try:
            message = self.contract.decode(
                "handle_pose", self.contract.take("handle_pose", payload)
            )
            robot = message["robot"]
            if key != keys.handle(robot):
                self.contract.rejected["handle_pose"] += 1
                raise BadMessage("handle_pose", "robot", "does not match the key")
            tracker = self._tracker_for(robot)
        except BadMessage as exc:
            self.contract.report(log, exc)
            return
        refused = tracker.offer(
            message["frame"],
            message["position"],
            message["orientation"],
            stamp_s=message["stamp_us"] / 1e6,
        )
        tracker.report(log, robot, refused)

    def _tracker_for(self, robot: str) -> HandleTracker:
        """The tracker of ``robot``, made on its first pose; when the table is full, one
        whose poses stopped (stale) makes room, never one in use.

        Raises:
            BadMessage: every tracker in the table is live.
        """
        with self._trackers_lock:
            tracker = self.trackers.get(robot)
            if tracker is not None:
                return tracker
            if len(self.trackers) >= MAX_TRACKED_ROBOTS:
                stale = [
                    name
                    for name, t in self.trackers.items()
                    if t.silence_s() > t.limits.stale_s and not self._live(name)
                ]
                if not stale:
                    self.contract.rejected["handle_pose"] += 1
                    raise BadMessage(
                        "handle_pose", "robot", f"{MAX_TRACKED_ROBOTS} robots' handles are live"
                    )
                del self.trackers[stale[0]]
            tracker = self.trackers[robot] = HandleTracker(self.calibration, self.limits)
            return tracker

    def _live(self, robot: str) -> bool:
        run = self.run_of(robot)
        return run is not None and not run.finished

    def _tracker_of(self, robot: str) -> HandleTracker | None:
        with self._trackers_lock:
            return self.trackers.get(robot)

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

    def __init__(self, session: zenoh.Session, calibration: Calibration | None = None) -> None:
        self.publishers = Publishers(session)
        self.sim = Simulator(Contract(), self.publishers, calibration)
        self._entities = [
            session.declare_subscriber(
                keys.handle("*"),
                lambda s: self.sim.handle_pose(s.payload, str(s.key_expr)),
            ),
            *robot_side.serve(session, self.sim),
        ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.sim.close()
        self.publishers.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-sim", description=__doc__)
    parser.add_argument(
        "--handle-calibration",
        type=Path,
        help="calibration of the tracker on cotransport/<robot>/handle (JSON, as the Fetch "
        "bridge's --tracker-calibration); default: poses in frame 'world', the sim's world",
    )
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        calibration = Calibration.load(args.handle_calibration) if args.handle_calibration else None
    except ParameterError as exc:
        parser.error(str(exc))
    return serve(
        zenoh_config.from_args(args),
        "simulator",
        lambda session: SimulatorService(session, calibration),
    )
