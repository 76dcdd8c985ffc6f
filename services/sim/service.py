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

Simulators scale out like pose workers: each has an id and a liveliness token
(``cotransport/sims/<id>``) and owns the robot namespaces ``<id>-…``, on which the API runs
an experiment's batches (``<id>-x0``, ``<id>-x1``, …). One started with ``--id ID``, a
replica on any host, serves those alone; the default one (id ``sim``) also serves every
namespace no other simulator owns (``fetch0``, a single robot's runs).
"""

from __future__ import annotations

import argparse
import logging
import re
import socket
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
        service: str = "sim",
    ) -> None:
        super().__init__(contract, publish, FetchKinematics(), service)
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


class OtherSims:
    """The ids of the other simulators on the bus, from their liveliness tokens: the
    default simulator leaves their namespaces to them."""

    def __init__(self, session: zenoh.Session, own_id: str) -> None:
        self.own_id = own_id
        self._live: set[str] = set()
        self._lock = threading.Lock()
        self._tokens = session.liveliness().declare_subscriber(
            keys.SIMS, self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        sim_id = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(sim_id)
            else:
                self._live.discard(sim_id)

    def own(self, robot: str) -> bool:
        """Whether another live simulator owns ``robot``'s namespace."""
        owner = keys.sim_of(robot)
        with self._lock:
            return owner != self.own_id and owner in self._live

    def close(self) -> None:
        self._tokens.undeclare()


class SimulatorService:
    """A :class:`Simulator` on a session, as simulator ``sim_id``: the default one
    (:data:`~cotransport.wire.keys.DEFAULT_SIM`) serves every namespace the others do not
    own, a replica only its own."""

    def __init__(
        self,
        session: zenoh.Session,
        calibration: Calibration | None = None,
        sim_id: str = keys.DEFAULT_SIM,
    ) -> None:
        self.sim_id = sim_id
        self.publishers = Publishers(session)
        service = "sim" if sim_id == keys.DEFAULT_SIM else f"sim {sim_id}"
        self.sim = Simulator(Contract(), self.publishers, calibration, service=service)
        self.others: OtherSims | None = None
        robots = keys.sim_robots(sim_id)
        serves = None
        if sim_id == keys.DEFAULT_SIM:
            others = self.others = OtherSims(session, sim_id)
            robots, serves = "*", lambda robot: not others.own(robot)

        def on_handle(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if serves is None or serves(keys.robot_of(key)):
                self.sim.handle_pose(sample.payload, key)

        self._entities = [
            session.declare_subscriber(keys.handle(robots), on_handle),
            *robot_side.serve(session, self.sim, robots, serves),
        ]
        self._token = session.liveliness().declare_token(keys.sim_token(sim_id))
        log.info("simulator %s serving cotransport/%s/**", sim_id, robots)

    def close(self) -> None:
        self._token.undeclare()
        for entity in self._entities:
            entity.undeclare()
        if self.others is not None:
            self.others.close()
        self.sim.close()
        self.publishers.close()


def sim_id_of(value: str) -> str:
    """A simulator id from ``--id``: as given, or ``auto`` (the host name, with what an id
    may not hold replaced by '_': each container of a scaled service has its own).

    Raises:
        ParameterError: not an id (letters, digits, '_'; at most 32).
    """
    if value == "auto":
        value = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname())[:32]
    if keys.SIM_ID.fullmatch(value) is None:
        raise ParameterError(
            "--id", f"{keys.SIM_ID.pattern} (no '-': the simulator owns '<id>-…')", repr(value)
        )
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-sim", description=__doc__)
    parser.add_argument(
        "--handle-calibration",
        type=Path,
        help="calibration of the tracker on cotransport/<robot>/handle (JSON, as the Fetch "
        "bridge's --tracker-calibration); default: poses in frame 'world', the sim's world",
    )
    parser.add_argument(
        "--id",
        default=keys.DEFAULT_SIM,
        help="this simulator's id; it owns the robot namespaces '<id>-…' (an experiment's "
        f"batches run there). Default {keys.DEFAULT_SIM!r}: also every namespace no other "
        "simulator owns. 'auto': the host name (a replica of a scaled service)",
    )
    zenoh_config.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        calibration = Calibration.load(args.handle_calibration) if args.handle_calibration else None
        sim_id = sim_id_of(args.id)
    except ParameterError as exc:
        parser.error(str(exc))
    return serve(
        zenoh_config.from_args(args),
        f"simulator {sim_id}",
        lambda session: SimulatorService(session, calibration, sim_id),
    )
