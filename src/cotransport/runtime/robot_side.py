"""The robot's half of the protocol, one implementation for the sim and the Fetch bridge.

A run on a robot namespace is set up by a get on ``cotransport/<robot>/robot/setup``: the
robot side makes one robot per lane (each lane a trial of the setup), answers with the
trajectory's length, the lanes and the digest of the specification, and publishes state
and human observation 0. Then, for every step t:

* ``lockstep``: the command of step t executes for one period, then state t + 1 is
  published (experiments run as fast as the planner);
* ``realtime``: a clock publishes state t + 1 one period after state t; a period whose
  command did not come runs with the robot stopped (the robot-side watchdog) and counts
  as missed.

The human observation is the run's human path (simulated or recorded, computed at setup),
or, for a tracked human, the latest pose of the robot side's :class:`HandleTracker` when the
step is published. A robot side that cannot go on (the tracker went quiet) halts the run:
it stops the robot and publishes a state whose ``halt`` says why, on which the planner's
run ends with that reason.

A run is forgotten, with every lane's path and state, at its planner's ``final`` command,
once it has halted, at the next setup (of any robot) once abandoned (its planner silent for
``ABANDONED_AFTER_S``), and after ``FORGET_AFTER_S`` of silence whatever comes: a robot
name's memory is not kept for a next setup that may never come.

A command for step t − 1 asks for state t again (the planner missed it); a command for any
other step is dropped. Every message is checked against the contract first; a bad one is
counted and dropped, never executed. This module holds no Zenoh: payloads come in through
:meth:`RobotSide.handle_setup` and :meth:`RobotSide.handle_command`, and go out through
the ``publish`` callback (:func:`serve` wires both to a session).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError
from cotransport.numerics.kinematics import N_INPUT, FetchKinematics
from cotransport.numerics.pose import wrap_angle
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime.setup import ABANDONED_AFTER_S, RunSetup, parse_setup
from cotransport.runtime.tracking import (
    HandleLostError,
    HandleTracker,
    matrix_of_pose,
    pose_of_matrix,
    rotation_angle,
)
from cotransport.spec import Clock, HumanSource
from cotransport.wire import auth, keys
from cotransport.wire.frames import max_frame_bytes
from cotransport.wire.messages import BadMessage, Contract, Payload, now_us

log = logging.getLogger("cotransport.robot")

#: ``publish(key, payload, attachment)``: how a robot side puts a signed frame on the wire.
Publish = Callable[[str, bytes, bytes], None]
#: A tracked run starts only with the handle this close to the gripper (m, rad): farther
#: means a wrong calibration or a person not in place, and the first step would lurch.
START_TOLERANCE_M = 0.10
START_TOLERANCE_RAD = 0.35
#: Longest halt reason sent (characters).
MAX_HALT_CHARS = 500
#: How often runs that ended or were left are looked for, to be forgotten (s).
FORGET_EVERY_S = 1.0
#: A run whose planner has been silent this long (s) is forgotten even if no other setup
#: comes (one that does forgets every run abandoned, silent ABANDONED_AFTER_S): no planner
#: waits this long for a step (its message timeout is 10 s).
FORGET_AFTER_S = 60.0


class SetupRefusedError(CotransportError):
    """A run cannot start here (the setup is refused with why)."""


@dataclass
class RobotRun:
    """One run on one robot namespace: its lanes' human paths and their state at ``step``."""

    setup: RunSetup
    human: FloatArray  # (lanes, T, 6) the handle each lane's human leads along
    base_xy: FloatArray  # (lanes, 2) at `step`
    theta: FloatArray  # (lanes, 8) at `step`
    step: int = 0
    u_executed: FloatArray = field(default_factory=lambda: np.zeros((1, N_INPUT)))
    pending: FloatArray | None = None  # realtime: the command taken during this period
    busy: bool = False  # lockstep: the command of `step` is executing
    missed: int = 0
    ended: bool = False  # superseded by another run, or the service closed
    body: Any = None  # what the robot side keeps of the run (a backend, a frame)
    key: bytes = field(default_factory=auth.new_key)  # signs its frames, checks commands
    heard_at: float = field(default_factory=time.monotonic)  # the planner's last command
    published: list[tuple[str, bytes, bytes]] = field(default_factory=list)  # step's frames
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def lanes(self) -> int:
        return len(self.human)

    @property
    def finished(self) -> bool:
        return self.ended or self.step >= self.human.shape[1] - 1

    @property
    def realtime(self) -> bool:
        return self.setup.spec.clock is Clock.REALTIME

    @property
    def tracked(self) -> bool:
        return self.setup.spec.human is HumanSource.TRACKED


class RobotSide:
    """The robot side of every run on the robot namespaces it serves.

    Subclasses say where a run's lanes start (:meth:`_prepare`) and how a command is
    executed (:meth:`_execute` in lockstep, :meth:`_take` and :meth:`_period_end` in
    realtime).

    Args:
        contract: The message validators.
        publish: ``publish(key, payload)`` puts a message on the wire.
        kinematics: The Fetch model (EE poses, the simulated human's start).
        service: The name setup replies give.
        namespace: The one robot namespace served, or None for any.
        tracker: The handle tracker of a tracked human (None: this robot side has none,
            and refuses tracked runs).
        max_lanes: The most lanes a run here has (None: any): a command frame larger than
            one of that many lanes is refused unread.
    """

    def __init__(
        self,
        contract: Contract,
        publish: Publish,
        kinematics: FetchKinematics,
        service: str,
        namespace: str | None = None,
        tracker: HandleTracker | None = None,
        max_lanes: int | None = None,
    ) -> None:
        self.contract = contract
        self.max_command_bytes = (
            None if max_lanes is None else max_frame_bytes("command", max_lanes)
        )
        self.tracker = tracker
        self.kinematics = kinematics
        self.service = service
        self.namespace = namespace
        self.counts: Counter[str] = Counter()
        self._publish_raw = publish
        self._runs: dict[str, RobotRun] = {}
        self._runs_lock = threading.Lock()
        self._closing = threading.Event()
        threading.Thread(target=self._forget_past_runs, name="robot-runs", daemon=True).start()

    # ------------------------------------------------------------------ hooks

    def _prepare(self, setup: RunSetup) -> tuple[FloatArray, FloatArray, Any]:
        """Where the run's lanes start, base (lanes, 2) and θ (lanes, 8) at rest, and what
        the subclass keeps of the run (``RobotRun.body``).

        Raises:
            CotransportError: The run cannot start (the setup is refused with why).
        """
        raise NotImplementedError

    def _execute(self, run: RobotRun, step: int, u: FloatArray) -> None:
        """Lockstep: execute the command of ``step`` (the caller holds ``run.lock`` and has
        marked ``run.busy``); end by :meth:`_advance` or by clearing ``run.busy``."""
        raise NotImplementedError

    def _take(self, run: RobotRun, u: FloatArray) -> None:
        """Realtime: a command arrived during the period (the caller holds ``run.lock``)."""
        run.pending = u

    def _period_end(
        self, run: RobotRun, u: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Realtime: the period ended with the command taken (None: none came). Returns
        base, θ and u as executed, or None to publish nothing this period."""
        raise NotImplementedError

    def _finished(self, run: RobotRun) -> None:
        """The run reached its last step (the robot may stop)."""

    def _halted(self, run: RobotRun, why: str) -> None:
        """The run was halted (the caller holds ``run.lock``): stop the robot."""

    def _tracker_of(self, robot: str) -> HandleTracker | None:
        """The handle tracker of ``robot``'s tracked human (None: there is none here)."""
        return self.tracker

    def _tracker_to_run(self, run: RobotRun) -> FloatArray:
        """(4, 4) the robot's fixed frame (the tracker's calibration target) in the run's
        world frame: the identity where they are one (the sim)."""
        return np.eye(4)

    # ------------------------------------------------------------------ setup

    def handle_setup(self, payload: Payload, key: str | None = None) -> bytes:
        """Answer a ``run_setup`` (with ``setup_reply``); never raises.

        Args:
            payload: The setup (its size is checked before it is copied or read).
            key: The key the setup was asked on; its robot must be the message's.
        """
        reply: dict[str, Any] = {"ok": False, "service": self.service}
        try:
            # One robot, in a live run: busy, whatever the setup says, and before reading it
            # (a setup is the largest message; a flood of them must not cost the run).
            busy = None if self.namespace is None else self._busy_with(self.namespace)
            if busy is None:
                setup = parse_setup(self.contract, self.contract.take("run_setup", payload))
                if key is not None and key != keys.robot_setup(setup.robot):
                    raise BadMessage("run_setup", "robot", "does not match the key")
                if self.namespace is not None and setup.robot != self.namespace:
                    raise BadMessage("run_setup", "robot", f"this service drives {self.namespace}")
                busy = self._busy_with(setup.robot)
            if busy is not None:
                if self.contract.may_log("busy setup"):
                    log.warning("setup refused: %s", busy)
                reply |= {"busy": True, "error": busy}
                return self.contract.encode("setup_reply", reply)
            run = self._start(setup)
            reply = {
                "ok": True,
                "service": self.service,
                "n_points": run.human.shape[1],
                "lanes": run.lanes,
                "spec_sha256": setup.spec.digest(),
                "run_key": run.key.hex(),
            }
        except BadMessage as exc:
            self.contract.report(log, exc)
            reply["error"] = str(exc)[:2000]
        except CotransportError as exc:
            log.warning("%s", exc)
            reply["error"] = str(exc)[:2000]
        return self.contract.encode("setup_reply", reply)

    def _busy_with(self, robot: str) -> str | None:
        """Why a new run may not start on ``robot`` now (None: it may)."""
        run = self.run_of(robot)
        if run is None:
            return None
        with run.lock:
            silent_s = time.monotonic() - run.heard_at
            if run.finished or silent_s > ABANDONED_AFTER_S:
                return None
            run_id = run.setup.run_id
            return f"robot {robot} is in run {run_id} (its planner heard {silent_s:.1f} s ago)"

    def _start(self, setup: RunSetup) -> RobotRun:
        self._forget_ended_runs(ABANDONED_AFTER_S)  # before this one takes its memory
        spec, kin = setup.spec, self.kinematics
        tracked = spec.human is HumanSource.TRACKED
        if tracked and self._tracker_of(setup.robot) is None:
            raise SetupRefusedError(
                f"{self.service}: no handle tracker for robot {setup.robot}, which a tracked "
                "human needs (the Fetch bridge's --tracker-topic; the sim takes the poses "
                f"on {keys.handle(setup.robot)})"
            )
        base_xy, theta, body = self._prepare(setup)
        lanes = len(setup.trials)
        if tracked:  # measured step by step; the spec allows one lane
            human = np.full((lanes, spec.points(), 6), np.nan)
        else:  # lane by lane: the lanes' paths are not held twice on the way
            human = np.empty((lanes, spec.points(), 6))
            for i, trial in enumerate(setup.trials):
                human[i] = spec.human_path(trial, kin)
        zeros = np.zeros((lanes, N_INPUT))
        run = RobotRun(setup, human, base_xy, theta, u_executed=zeros, body=body)
        if tracked:
            self._check_start(run)
        with self._runs_lock:
            old, self._runs[setup.robot] = self._runs.get(setup.robot), run
        if old is not None:
            with old.lock:
                old.ended = True  # stops its clock; its commands are dropped from now on
        log.info(
            "robot %s: run %s, %d lane(s) of %s (%d points, %s, %s clock)",
            setup.robot, setup.run_id, lanes, spec.trajectory_name, human.shape[1],
            spec.backend, spec.clock,
        )  # fmt: skip
        with run.lock:
            self._publish(run)
        if run.realtime:
            threading.Thread(target=self._clock, args=(run,), daemon=True).start()
        return run

    def _check_start(self, run: RobotRun) -> None:
        """A tracked run starts with the handle at the gripper, or not at all."""
        try:
            handle = self._tracked_pose(run)
        except HandleLostError as exc:
            raise SetupRefusedError(f"{exc}: the run cannot start") from None
        ee = self.kinematics.ee_pose(run.base_xy[0], run.theta[0])
        off_m = float(np.linalg.norm(handle[:3] - ee[:3]))
        off_rad = rotation_angle(matrix_of_pose(handle), matrix_of_pose(ee))
        if off_m > START_TOLERANCE_M or off_rad > START_TOLERANCE_RAD:
            raise SetupRefusedError(
                f"the tracked handle is {off_m:.3f} m and {off_rad:.2f} rad from the gripper "
                f"(at most {START_TOLERANCE_M} m, {START_TOLERANCE_RAD} rad): check the "
                "calibration, and that the person holds the object"
            )
        run.human[:, 0] = handle

    def _tracked_pose(self, run: RobotRun) -> FloatArray:
        """The tracked handle (6,) in the run's frame now, its angles continuous with the
        step before.

        Raises:
            HandleLostError: the tracker gave no fresh pose.
        """
        tracker = self._tracker_of(run.setup.robot)
        if tracker is None:
            raise HandleLostError(f"no handle tracker for robot {run.setup.robot}")
        pose = pose_of_matrix(self._tracker_to_run(run) @ tracker.handle())
        if run.step > 0:
            before = run.human[0, run.step - 1, 3:]
            pose[3:] = before + wrap_angle(pose[3:] - before)
        return pose

    def halt(self, run: RobotRun, why: str) -> None:
        """End ``run`` here (the caller holds ``run.lock``): stop the robot, and tell the
        planner why with a state whose ``halt`` says it."""
        if run.finished:
            return
        run.ended = True
        self.counts["halted"] += 1
        log.error("robot %s: run %s halted: %s", run.setup.robot, run.setup.run_id, why)
        self._halted(run, why)
        head = self._head(run, run.step + 1, halt=why[:MAX_HALT_CHARS])
        state = self.contract.encode_frame(
            "robot_state", self._state_head(run, head), self._state(run), check=False
        )
        self._publish_raw(keys.state(run.setup.robot), state, auth.sign(run.key, state))

    def run_of(self, robot: str) -> RobotRun | None:
        with self._runs_lock:
            return self._runs.get(robot)

    def _forget(self, run: RobotRun) -> None:
        """End ``run`` and let go of all it holds, its lanes' paths and state (the caller
        holds ``run.lock``): a robot name's memory is not kept for a next setup that may
        never come."""
        run.ended = True
        with self._runs_lock:
            if self._runs.get(run.setup.robot) is run:
                del self._runs[run.setup.robot]
                log.info("robot %s: run %s forgotten", run.setup.robot, run.setup.run_id)

    def _forget_past_runs(self) -> None:
        """Every ``FORGET_EVERY_S``, until closed: forget the runs that ended, or that
        nobody has commanded for ``FORGET_AFTER_S``."""
        while not self._closing.wait(FORGET_EVERY_S):
            self._forget_ended_runs(FORGET_AFTER_S)

    def _forget_ended_runs(self, silent_s: float) -> None:
        """Forget runs that ended (halted, say) or whose planner has been silent for
        ``silent_s`` (a setup that no command followed, a planner that died); such a run's
        robot is stopped first. (A method of its own: its references to the runs go when it
        returns.)"""
        with self._runs_lock:
            runs = list(self._runs.values())
        for run in runs:
            with run.lock:
                abandoned = time.monotonic() - run.heard_at > silent_s
                if not (run.ended or abandoned):
                    continue
                if not run.finished:
                    log.warning("robot %s: run %s abandoned", run.setup.robot, run.setup.run_id)
                    run.ended = True
                    self._finished(run)
                self._forget(run)

    # ------------------------------------------------------------------ commands

    def handle_command(
        self, payload: Payload, key: str | None = None, tag: bytes | None = None
    ) -> None:
        """Take a ``command`` frame signed (``tag``) with the run's key; never raises. Its
        size is checked before it is copied or read (``max_lanes``)."""
        try:
            data = self.contract.take("command", payload, self.max_command_bytes)
            frame = self.contract.decode_frame("command", data)
            robot, run_id = frame.header["robot"], frame.header["run_id"]
            if key is not None and key != keys.command(robot):
                raise BadMessage("command", "robot", "does not match the key")
            run = self.run_of(robot)
            if run is None or run_id != run.setup.run_id:
                raise BadMessage("command", "run_id", "no such run on this robot")
            if not auth.signed_by(run.key, data, tag):
                self.contract.rejected["command"] += 1
                raise BadMessage("command", "$", "not signed by the run's planner")
            if frame.header["lanes"] != run.lanes:
                raise BadMessage("command", "lanes", f"the run has {run.lanes}")
        except BadMessage as exc:
            self.contract.report(log, exc)
            return
        step, u = frame.header["step"], np.array(frame.arrays["u"])
        with run.lock:
            run.heard_at = time.monotonic()
            if frame.header.get("final"):
                if not run.finished:
                    log.info("robot %s: run %s ended by its planner", robot, run_id)
                    run.ended = True
                    self._finished(run)
                self._forget(run)
                return
            if step == run.step - 1 and not run.ended:  # the planner missed our state
                self._publish_again(run)
                return
            if step != run.step or run.finished:
                self.counts["out_of_step"] += 1
                log.warning("robot %s: command for step %d at step %d", robot, step, run.step)
                return
            if run.realtime:
                if run.pending is None:
                    self._take(run, u)
                return
            if run.busy:
                return  # the same command again while it is being executed
            run.busy = True
            self._execute(run, step, u)

    def _advance(
        self, run: RobotRun, base_xy: FloatArray, theta: FloatArray, u_executed: FloatArray
    ) -> None:
        """The period of ``run.step`` ended here: publish the next step (holds run.lock)."""
        run.base_xy, run.theta, run.u_executed = base_xy, theta, u_executed
        run.step += 1
        run.busy = False
        self._publish(run)
        if run.finished:
            self._finished(run)

    def _clock(self, run: RobotRun) -> None:
        """Realtime: one step per period on the wall clock."""
        tick = time.monotonic()
        while not self._closing.is_set():
            tick += DT_S
            self._closing.wait(max(0.0, tick - time.monotonic()))
            with run.lock:
                if run.finished:
                    return
                u, run.pending = run.pending, None
                if u is None:
                    run.missed += 1
                ended = self._period_end(run, u)
                if ended is not None:
                    self._advance(run, *ended)

    # ------------------------------------------------------------------ publishing

    def _publish(self, run: RobotRun) -> None:
        """State and human observation of ``run.step`` (the caller holds ``run.lock``)."""
        setup = run.setup
        if run.tracked and run.step > 0:  # step 0's was taken by the setup's check
            try:
                run.human[:, run.step] = self._tracked_pose(run)
            except HandleLostError as exc:
                self.halt(run, str(exc))
                return
        head, arrays = self._head(run, run.step), self._state(run)
        if not all(np.all(np.isfinite(a)) for _, a in arrays):
            self.counts["unpublished"] += 1
            log.error("robot %s: non-finite state at step %d not published", setup.robot, run.step)
            return
        human = self.contract.encode_frame(
            "human_observation", head, [("pose", run.human[:, run.step])], check=False
        )
        state = self.contract.encode_frame(
            "robot_state", self._state_head(run, head), arrays, check=False
        )
        run.published = [
            (keys.human(setup.robot), human, auth.sign(run.key, human)),
            (keys.state(setup.robot), state, auth.sign(run.key, state)),
        ]
        self._publish_again(run)

    @staticmethod
    def _head(run: RobotRun, step: int, **extra: Any) -> dict[str, Any]:
        """The header of ``run``'s frames of ``step``."""
        setup = run.setup
        return {
            "robot": setup.robot,
            "run_id": setup.run_id,
            "step": step,
            "stamp_us": now_us(),
            "lanes": run.lanes,
            **extra,
        }

    @staticmethod
    def _state_head(run: RobotRun, head: dict[str, Any]) -> dict[str, Any]:
        """A state frame's header: in realtime, with the periods run without a command."""
        return {**head, "missed": run.missed} if run.realtime else head

    def _state(self, run: RobotRun) -> list[tuple[str, FloatArray]]:
        """The arrays of ``run``'s state now, in the robot_state frame's order."""
        ee = self.kinematics.ee_pose(run.base_xy, run.theta)
        return [
            ("base_xy", run.base_xy),
            ("theta", run.theta),
            ("ee_pose", ee),
            ("u_executed", run.u_executed),
        ]

    def _publish_again(self, run: RobotRun) -> None:
        """The frames of ``run.step`` as they were first sent (the same bytes: the planner
        and the predictor may each hold one copy, and their tags must agree)."""
        for key, payload, tag in run.published:
            self._publish_raw(key, payload, tag)

    def close(self) -> None:
        """End every run (their clocks stop)."""
        log.info("%s: %s", self.service, self.contract.summary())
        self._closing.set()
        with self._runs_lock:
            runs = list(self._runs.values())
        for run in runs:
            with run.lock:
                run.ended = True


def serve(
    session: zenoh.Session,
    side: RobotSide,
    robot: str = "*",
    serves: Callable[[str], bool] | None = None,
) -> list[zenoh.Queryable[None] | zenoh.Subscriber[None]]:
    """Wire a robot side to a session: its setup queryable and command subscriber, for the
    robot namespaces ``robot`` (a key chunk) matches and, of those, the ones ``serves``
    takes (the others are another robot side's: not answered, not even decoded)."""

    def on_setup(query: zenoh.Query) -> None:
        with query:  # always finalized: the planner must not wait for its timeout
            key = str(query.key_expr)
            if serves is not None and not serves(keys.robot_of(key)):
                return
            payload = query.payload if query.payload is not None else b""
            query.reply(query.key_expr, side.handle_setup(payload, key))

    def on_command(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        # The payload as Zenoh holds it: copied only once its size is known to be right.
        if serves is None or serves(keys.robot_of(key)):
            side.handle_command(sample.payload, key, auth.attachment_of(sample))

    return [
        session.declare_queryable(keys.robot_setup(robot), on_setup),
        session.declare_subscriber(keys.command(robot), on_command),
    ]
