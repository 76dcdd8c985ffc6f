"""The bridge's control logic: the robot side of the protocol for the real Fetch, with safety.

:class:`Bridge` is the sim's robot side (:mod:`cotransport.runtime.robot_side`, the same
setup, commands, states and clocks) for one robot and one lane: a command of step t is
checked and clipped, sent to the robot, executed for one period τ and answered with state
t + 1 (lockstep), or sent at once and reported by a 10 Hz clock (realtime). It drives
anything that implements :class:`Robot` (the ROS 1 Fetch in ``ros_robot.py``, an in-memory
robot in the tests) and publishes through a callback, so it holds no Zenoh and no ROS.

Frames: the run's world frame is the base's odometry pose when the run was set up, so a
run starts at base (0, 0) with φ = 0 exactly as in the sim; φ is the base yaw since then,
unwrapped (it is not limited to (−π, π]).

The human: with a handle tracker (``tracker``, fed by a ROS ``PoseStamped`` topic), runs
whose human is ``tracked`` publish the tracked handle, calibrated into the run's frame, as
each step's human observation, and only those runs are taken: a person holds the object.
A tracker quiet for its staleness limit, or a second node on its topic, stops the robot at
once (checked with the watchdog, every 5 ms), engages the e-stop latch, which the operator
releases, and halts the run with the reason. Without a tracker the bridge simulates the
human exactly as the sim does, from the run setup's trajectory, seed and trial
(:meth:`cotransport.spec.RunSpec.human_path`).
"""

from __future__ import annotations

import json
import logging
import math
import queue
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError, ParameterError
from cotransport.numerics.kinematics import ARM_JOINTS, CARRY_POSTURE, N_INPUT, FetchKinematics
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime.robot_side import Publish, RobotRun, RobotSide, SetupRefusedError
from cotransport.runtime.setup import RunSetup
from cotransport.runtime.tracking import HandleTracker
from cotransport.spec import HumanSource
from cotransport.wire import operators
from cotransport.wire.messages import BadMessage, Contract, Payload

from .safety import CommandGuard, CommandRefusedError, EStopLatch, Watchdog

log = logging.getLogger("cotransport.fetch_bridge")

SERVICE = "fetch_bridge"
#: Duration of the goal that holds the arm where it is (s).
HOLD_S = 0.1
#: How often the watchdog looks (s); it fires at most this late.
WATCHDOG_POLL_S = 0.005
#: How long to wait for measurements taken after a period ended (s; the Fetch publishes
#: /joint_states and /odom at 100 Hz), and how often to look for them.
SETTLE_S = 0.03
SETTLE_POLL_S = 0.002
#: Robot names allowed in the keys (schemas/common.json).
ROBOT_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


class Members(list[tuple[str, Any]]):
    """A JSON object's members in order, a name given twice kept twice."""


class RobotDataError(CotransportError):
    """The robot's measurements are stale or not finite; nothing is published from them."""


class RobotReading(NamedTuple):
    """The robot's latest measurements, in its own odometry frame."""

    odom_xy: FloatArray  # (2,) base position (m)
    odom_yaw_rad: float
    arm_rad: FloatArray  # (7,) arm joint positions, ARM_JOINTS order
    torso_m: float
    age_s: float  # time since the oldest of the measurements above arrived


class Robot(Protocol):
    """What the bridge needs of a robot."""

    def read(self) -> RobotReading:
        """The latest measurements (never blocks)."""
        ...

    def drive(self, v_mps: float, eta_radps: float) -> None:
        """Command the base's forward speed and yaw rate."""
        ...

    def arm_goal(self, positions: FloatArray, velocities: FloatArray, duration_s: float) -> None:
        """Send the arm a goal: reach ``positions`` (7,) with ``velocities`` (7,) after
        ``duration_s`` from now, starting from where it is."""
        ...

    def cancel_arm(self) -> None:
        """Cancel the arm's goals (its controller then holds where it is)."""
        ...


@dataclass(frozen=True)
class BridgeConfig:
    """Settings of one bridge.

    Attributes:
        robot: the robot's name in the keys (``cotransport/<robot>/...``).
        watchdog_s: stop the robot when no valid command came for this long.
        speed_scale: factor in (0, 1] on every speed limit.
        arm_only: never move the base.
        posture_tolerance_rad: how far each arm joint may be from the carry posture when a
            run is set up (the run's trajectory starts at the carry posture's EE pose).
        torso_tolerance_m: how far the torso may be from the model's height.
        stale_s: measurements older than this stop the robot and are not published.
        estop_keys: operators' keys (``wire.operators``): with any, an e-stop is released
            only by the operator who engaged it, and never by an unsigned message.
    """

    robot: str
    watchdog_s: float = 0.25
    speed_scale: float = 1.0
    arm_only: bool = False
    posture_tolerance_rad: float = 0.05
    torso_tolerance_m: float = 0.01
    stale_s: float = 0.5
    estop_keys: dict[str, bytes] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not ROBOT_NAME.fullmatch(self.robot):
            raise ParameterError("robot", f"a name matching {ROBOT_NAME.pattern}", self.robot)
        for name in ("watchdog_s", "posture_tolerance_rad", "torso_tolerance_m", "stale_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(name, "a positive number", value)


class RunFrame:
    """The run's world frame: the base's odometry pose at setup, φ unwrapped since then."""

    def __init__(self, reading: RobotReading) -> None:
        self.origin_xy = np.array(reading.odom_xy, dtype=np.float64)
        self.origin_yaw_rad = float(reading.odom_yaw_rad)
        self._last_yaw_rad = self.origin_yaw_rad
        self._phi_rad = 0.0

    def express(self, reading: RobotReading) -> tuple[FloatArray, FloatArray]:
        """Base position (2,) and θ (8,) of ``reading`` in the run frame.

        Readings must come in time order and less than π of yaw apart (0.1 s at the base's
        4.5 rad/s is 0.45 rad), which is how φ is unwrapped.
        """
        self._phi_rad += math.remainder(reading.odom_yaw_rad - self._last_yaw_rad, 2.0 * math.pi)
        self._last_yaw_rad = reading.odom_yaw_rad
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        dx, dy = np.asarray(reading.odom_xy, dtype=np.float64) - self.origin_xy
        base_xy = np.array([c * dx + s * dy, -s * dx + c * dy])
        theta = np.concatenate([[self._phi_rad], reading.arm_rad])
        return base_xy, theta


class Bridge(RobotSide):
    """One robot behind the wire contract, with the robot-side safety.

    Args:
        robot: the robot driven.
        config: the bridge's settings.
        publish: ``publish(key, payload)`` puts a message on the wire.
        contract: the message validators (one is made if not given).
        kinematics: the Fetch model (EE pose, limits).
        clock: monotonic seconds (tests may pass their own).
        tracker: the handle tracker of the person at the other end (None: the human is
            simulated, as in the sim).

    Lock order: a run's ``lock`` before ``_motion_lock``; everything that moves or stops
    the robot holds ``_motion_lock``, which is where the e-stop and the watchdog are
    checked, so no command is ever sent after an e-stop or past an expired watchdog.
    """

    def __init__(
        self,
        robot: Robot,
        config: BridgeConfig,
        publish: Publish,
        contract: Contract | None = None,
        kinematics: FetchKinematics | None = None,
        clock: Callable[[], float] = time.monotonic,
        tracker: HandleTracker | None = None,
    ) -> None:
        super().__init__(
            contract or Contract(),
            publish,
            kinematics or FetchKinematics(),
            SERVICE,
            config.robot,
            tracker,
            max_lanes=1,
        )
        self.robot = robot
        self.config = config
        self.guard = CommandGuard(self.kinematics.limits, DT_S, config.speed_scale, config.arm_only)
        self.watchdog = Watchdog(config.watchdog_s)
        self.estop = EStopLatch(signed_only=bool(config.estop_keys))
        self._clock_s = clock
        self._motion_lock = threading.Lock()
        self._moving = False
        self._halting = ""  # the run whose tracker loss stopped the robot
        self._queue: queue.Queue[tuple[RobotRun, int, FloatArray] | None] = queue.Queue()
        self._threads = [
            threading.Thread(target=self._control_loop, name="bridge-control", daemon=True),
            threading.Thread(target=self._watchdog_loop, name="bridge-watchdog", daemon=True),
        ]

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def close(self) -> None:
        """End every run, stop the robot, end the threads."""
        super().close()
        self.stop("bridge shutting down", force=True)
        self._queue.put(None)
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)

    @property
    def run(self) -> RobotRun | None:
        return self.run_of(self.config.robot)

    # ------------------------------------------------------------------ motion and stops

    def stop(self, why: str, force: bool = False) -> None:
        """Zero base speed and hold the arm where it is (if moving, or always if ``force``)."""
        with self._motion_lock:
            self._stop_locked(why, force)

    def _stop_locked(self, why: str, force: bool) -> None:
        if not (self._moving or force):
            return
        # Each part on its own: a base that cannot be told must not keep the arm moving.
        try:
            self.robot.drive(0.0, 0.0)
        except Exception:
            log.exception("robot %s: zero Twist failed", self.config.robot)
        try:
            hold = np.asarray(self.robot.read().arm_rad, dtype=np.float64)
            if hold.shape == (len(ARM_JOINTS),) and np.all(np.isfinite(hold)):
                self.robot.arm_goal(hold, np.zeros(len(ARM_JOINTS)), HOLD_S)
            else:  # no finite place to hold at: let the controller stop where it is
                self.robot.cancel_arm()
        except Exception:
            log.exception("robot %s: holding the arm failed", self.config.robot)
        was_moving, self._moving = self._moving, False
        self.watchdog.disarm()
        self.counts["stops"] += 1
        if was_moving or self.contract.may_log("stop at rest"):  # e-stops can come in floods
            log.warning(
                "robot %s: stopped (%s)%s",
                self.config.robot,
                why,
                "" if was_moving else ", at rest",
            )

    def _send(self, u: FloatArray, arm_target: FloatArray) -> bool:
        """Send a guarded command; False (nothing sent) while the e-stop is engaged."""
        with self._motion_lock:
            if self.estop.engaged:
                return False
            self.robot.drive(float(u[0]), float(u[1]))
            self.robot.arm_goal(arm_target, u[2:], DT_S)
            self._moving = True
            self.watchdog.feed(self._clock_s())
            return True

    def _watchdog_loop(self) -> None:
        while not self._closing.wait(WATCHDOG_POLL_S):
            with self._motion_lock:
                now = self._clock_s()
                if self.watchdog.expired(now):
                    self.counts["watchdog"] += 1
                    silence = self.watchdog.silence_s(now)
                    self._stop_locked(f"watchdog: no valid command for {silence:.3f} s", False)
            try:
                self._check_tracker()
            except Exception:  # the watchdog must outlive a bug here: stop, and go on
                log.exception("robot %s: checking the tracker failed", self.config.robot)
                self.stop("internal error in the tracker check", force=True)

    def _check_tracker(self) -> None:
        """A tracked run whose handle is lost stops now, not at its next step (the base
        keeps its speed between steps): stopped and latched here, under the motion lock
        alone; the run is halted by a thread of its own, which may wait for the run's lock
        (held while a step's state is published) without holding up the watchdog."""
        run, tracker = self.run, self.tracker
        if run is None or tracker is None or not run.tracked or run.finished:
            return
        why = tracker.lost()
        if not why or self._halting == run.setup.run_id:
            return
        self._halting = run.setup.run_id
        self._latch(why)
        threading.Thread(target=self._halt_run, args=(run, why), daemon=True).start()

    def _halt_run(self, run: RobotRun, why: str) -> None:
        with run.lock:
            self.halt(run, why)

    def _latch(self, why: str) -> None:
        """Stop, and latch: the robot moves again only after the operator's release."""
        with self._motion_lock:
            self.estop.engage(0, why, time.time_ns())
            self.counts["tracker_stops"] += 1
            self._stop_locked(why, True)
        log.error(
            "robot %s: E-STOP engaged by the bridge (%s); release it when the tracker is back",
            self.config.robot,
            why,
        )
        if self.tracker is not None:
            log.info(
                "robot %s: handle poses at the halt: %s", self.config.robot, self.tracker.summary()
            )

    def _halted(self, run: RobotRun, why: str) -> None:
        if self._halting != run.setup.run_id:  # lost at a step, not by the watchdog's check
            self._halting = run.setup.run_id
            self._latch(why)

    def _tracker_to_run(self, run: RobotRun) -> FloatArray:
        frame: RunFrame = run.body
        c, s = math.cos(frame.origin_yaw_rad), math.sin(frame.origin_yaw_rad)
        odom_in_run = np.eye(4)
        odom_in_run[:2, :2] = [[c, s], [-s, c]]
        odom_in_run[:2, 3] = -odom_in_run[:2, :2] @ frame.origin_xy
        return odom_in_run

    def _reading(self, measured_after_s: float | None = None) -> RobotReading:
        """The latest measurements, refused if stale or not finite.

        Args:
            measured_after_s: wait (up to :data:`SETTLE_S`) for measurements that arrived
                after this time on the bridge's clock: the state at the end of a period
                must not be one measured before it ended.
        """
        reading = self.robot.read()
        if measured_after_s is not None:
            now = self._clock_s
            give_up = now() + SETTLE_S
            while now() - reading.age_s < measured_after_s and now() < give_up:
                self._closing.wait(SETTLE_POLL_S)
                reading = self.robot.read()
        if not reading.age_s <= self.config.stale_s:
            raise RobotDataError(
                f"robot data {reading.age_s:.3f} s old (limit {self.config.stale_s} s): "
                "are /joint_states and /odom still coming?"
            )
        values = [*reading.odom_xy, reading.odom_yaw_rad, *reading.arm_rad, reading.torso_m]
        if not all(math.isfinite(v) for v in values):
            raise RobotDataError(f"non-finite robot data {values}")
        return reading

    # ------------------------------------------------------------------ setup

    def _check_posture(self, reading: RobotReading) -> None:
        torso_off = reading.torso_m - self.kinematics.torso_height_m
        if abs(torso_off) > self.config.torso_tolerance_m:
            raise SetupRefusedError(
                f"torso at {reading.torso_m:.3f} m, the model has "
                f"{self.kinematics.torso_height_m:.3f} m (tolerance "
                f"{self.config.torso_tolerance_m} m): raise or lower the torso first"
            )
        off = np.asarray(reading.arm_rad) - np.asarray(CARRY_POSTURE[1:])
        worst = int(np.argmax(np.abs(off)))
        if abs(off[worst]) > self.config.posture_tolerance_rad:
            raise SetupRefusedError(
                f"arm not at the carry posture: {ARM_JOINTS[worst]} is {off[worst]:+.3f} rad "
                f"off (tolerance {self.config.posture_tolerance_rad} rad); move it there "
                "first (--go-to-carry)"
            )

    def _prepare(self, setup: RunSetup) -> tuple[FloatArray, FloatArray, RunFrame]:
        if len(setup.trials) != 1:
            raise SetupRefusedError(
                f"the Fetch bridge drives one robot: a run of one lane, not {len(setup.trials)}"
            )
        if self.tracker is not None and setup.spec.human is not HumanSource.TRACKED:
            raise SetupRefusedError(
                f"robot {self.config.robot} follows a tracked person (--tracker-topic): "
                f"a run whose human is {setup.spec.human.value!r} would lead them along a "
                "path nobody walks; set human to 'tracked'"
            )
        reading = self._reading()
        self._check_posture(reading)
        frame = RunFrame(reading)
        base_xy, theta = frame.express(reading)
        self.stop(f"run {setup.run_id} set up")
        if self.estop.engaged:
            log.warning(
                "robot %s: run %s set up with the e-stop engaged; commands are refused "
                "until it is released",
                self.config.robot,
                setup.run_id,
            )
        log.info(
            "robot %s: run %s: odometry origin %s, yaw %.3f",
            self.config.robot,
            setup.run_id,
            np.round(frame.origin_xy, 3).tolist(),
            frame.origin_yaw_rad,
        )
        return base_xy[None], theta[None], frame

    # ------------------------------------------------------------------ commands

    def _guarded(self, run: RobotRun, step: int, u: FloatArray) -> FloatArray | None:
        """Check, clip and send a command from the robot's measured state; the command as
        sent, or None (refused: the robot is stopped, or the e-stop holds it)."""
        try:
            reading = self._reading()
            guarded = self.guard.check(
                u, run.body.express(reading)[1], run.u_executed[0], run.setup.spec.actuator_model()
            )
        except (RobotDataError, CommandRefusedError) as exc:
            self.counts["refused"] += 1
            log.error("robot %s: step %d: %s", self.config.robot, step, exc)
            self.stop(str(exc))
            return None
        if guarded.changes:
            self.counts["clipped"] += 1
            log.warning(
                "robot %s: step %d: command clipped to the limits: %s",
                self.config.robot,
                step,
                ", ".join(guarded.changes),
            )
        if not self._send(guarded.u, guarded.arm_target):
            self.counts["refused"] += 1
            log.warning(
                "robot %s: step %d: command refused, e-stop engaged (%s)",
                self.config.robot,
                step,
                self.estop.reason,
            )
            return None
        return guarded.u

    def _execute(self, run: RobotRun, step: int, u: FloatArray) -> None:
        # Lockstep: the period takes τ, so it runs on the control thread, not on Zenoh's.
        self._queue.put((run, step, u[0]))

    def _control_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            run, step, u = item
            try:
                self._lockstep(run, step, u)
            except Exception:  # a bug here must stop the robot, not the bridge
                log.exception("robot %s: step %d failed", self.config.robot, step)
                self.stop("internal error", force=True)
                with run.lock:
                    run.busy = False

    def _lockstep(self, run: RobotRun, step: int, u_asked: FloatArray) -> None:
        """Execute the command of ``step`` for one period, then publish state ``step + 1``."""
        with run.lock:
            if run.ended or run.step != step:
                run.busy = False
                return
            sent = self._guarded(run, step, u_asked)
            if sent is None:
                run.busy = False
                return
            sent_at = self._clock_s()
        self._closing.wait(max(0.0, sent_at + DT_S - self._clock_s()))
        with run.lock:
            if run.ended or run.step != step:
                run.busy = False
                return
            try:
                reading = self._reading(measured_after_s=sent_at + DT_S)
            except RobotDataError as exc:
                log.error("robot %s: after step %d: %s", self.config.robot, step, exc)
                run.busy = False
                self.stop(str(exc))
                return
            base_xy, theta = run.body.express(reading)
            self._advance(run, base_xy[None], theta[None], sent[None])

    def _take(self, run: RobotRun, u: FloatArray) -> None:
        """Realtime: send the command now; the clock reports the state at the period's end."""
        sent = self._guarded(run, run.step, u[0])
        if sent is not None:
            run.pending = sent[None]

    def _period_end(
        self, run: RobotRun, u: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        if u is None:
            self.stop(f"realtime: no command for step {run.step}")
            u = np.zeros((1, N_INPUT))
        try:
            reading = self._reading()
        except RobotDataError as exc:
            log.error("robot %s: at step %d: %s", self.config.robot, run.step, exc)
            self.stop(str(exc))
            return None
        base_xy, theta = run.body.express(reading)
        return base_xy[None], theta[None], u

    def _finished(self, run: RobotRun) -> None:
        self.stop(f"run {run.setup.run_id} finished")

    # ------------------------------------------------------------------ e-stop

    def handle_estop(self, data: Payload, tags: bytes | None = None) -> None:
        """Take an ``estop`` message (``tags``: its attachment): engage (stop now, latch) or
        release; never raises. A payload larger than an e-stop can be is refused unread."""
        try:
            payload = self.contract.take("estop", data)
        except BadMessage as exc:
            self.contract.report(log, exc)
            return
        try:
            message = self.contract.decode("estop", payload)
            if message["robot"] != self.config.robot:
                raise BadMessage("estop", "robot", "does not match the key")
        except BadMessage as exc:
            self.contract.report(log, exc)
            if not self._asks_to_stop(payload):
                return
            # Stopping is never refused: an engagement that breaks the contract elsewhere
            # (a long reason, a field too many) still engages, as anyone's.
            message = {
                "robot": self.config.robot,
                "engaged": True,
                "stamp_us": 0,
                "reason": f"malformed e-stop message ({exc})",
            }
        authority = operators.authority_of(
            message.get("authority"), payload, tags, self.config.estop_keys
        )
        who = authority or "anyone"
        if message.get("authority") and not authority:
            who = f"{message['authority']!r}, unverified"
        reason, now_ns = message.get("reason", ""), time.time_ns()
        with self._motion_lock:
            if message["engaged"]:
                self.estop.engage(message["stamp_us"] * 1000, reason, now_ns, authority)
                self.counts["estop"] += 1
                self._stop_locked(f"E-STOP engaged: {reason or 'no reason given'}", True)
                if not self.contract.may_log("estop engaged"):
                    return
                log.error(
                    "robot %s: E-STOP engaged by %s (%s); every command is refused until released",
                    self.config.robot,
                    who,
                    reason or "no reason given",
                )
                return
            refusal = self.estop.refusal(message["stamp_us"] * 1000, now_ns, authority)
            if refusal:
                self.counts["release_refused"] += 1
                if not self.contract.may_log("estop release refused"):
                    return
                log.error(
                    "robot %s: e-stop release by %s ignored: %s; the e-stop stays engaged",
                    self.config.robot,
                    who,
                    refusal,
                )
            elif not self.estop.release(message["stamp_us"] * 1000, now_ns, authority):
                if self.contract.may_log("estop released"):
                    log.warning(
                        "robot %s: %s released their e-stop; still engaged by %s",
                        self.config.robot,
                        who,
                        ", ".join(sorted(self.estop.holders)),
                    )
            elif self.contract.may_log("estop released"):
                log.warning(
                    "robot %s: e-stop released by %s (%s); commands are accepted again",
                    self.config.robot,
                    who,
                    reason or "no reason given",
                )

    def _asks_to_stop(self, payload: bytes) -> bool:
        """Whether a message the contract refused is still, as JSON, an engagement of this
        robot: an object with ``"engaged": true`` and this robot's name (read only because
        it is no larger than an e-stop may be: ``MAX_BYTES_OF``). A name given twice counts
        in either reading: any ``"engaged": true`` and any ``"robot"`` of this one stop it."""
        try:
            message = json.loads(payload, object_pairs_hook=Members)
        except (ValueError, RecursionError):
            return False
        return (
            isinstance(message, Members)
            and any(name == "engaged" and value is True for name, value in message)
            and any(name == "robot" and value == self.config.robot for name, value in message)
        )

    # ------------------------------------------------------------------ posture

    def move_arm_to(self, positions: FloatArray, max_speed_radps: float) -> float:
        """Send the arm to ``positions`` (7,) slowly, within the joint limits, from rest.

        Used before a run (the carry posture); the watchdog does not stop this motion, the
        e-stop does. Returns the goal's duration (s).

        Raises:
            CommandRefusedError: the e-stop is engaged, or the target is not finite.
            RobotDataError: the robot's measurements are stale.
        """
        target = np.asarray(positions, dtype=np.float64)
        if target.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(target)):
            raise CommandRefusedError(f"arm target {target.tolist()}")
        limits = self.kinematics.limits
        target = np.clip(target, limits.theta_lower[1:], limits.theta_upper[1:])
        distance = float(np.max(np.abs(target - self._reading().arm_rad)))
        speed = min(max_speed_radps, float(np.min(self.guard.limits.u_max[2:])))
        duration_s = max(1.0, distance / speed)
        with self._motion_lock:
            if self.estop.engaged:
                raise CommandRefusedError(f"e-stop engaged ({self.estop.reason})")
            self.robot.drive(0.0, 0.0)
            self.robot.arm_goal(target, np.zeros(len(ARM_JOINTS)), duration_s)
        log.info(
            "robot %s: arm to %s in %.1f s", self.config.robot, np.round(target, 3), duration_s
        )
        return duration_s
