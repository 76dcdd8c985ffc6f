"""The bridge's logic and safety rules against an in-memory robot (no ROS, no Zenoh).

The same :class:`Bridge` runs in the bridge process in front of ROS; here it drives a robot
that records every call, so clipping, refusal, the watchdog's timing, the e-stop latch,
the run frame and the repeat protocol are checked call by call. test_bridge.py checks the
same rules through the real process, rosmaster and the fake Fetch.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from cotransport.checks import FloatArray
from cotransport.errors import ParameterError
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.runtime.setup import RunSetup
from cotransport.runtime.tracking import HandleTracker, TrackerLimits
from cotransport.services.fetch_bridge.bridge import (
    Bridge,
    BridgeConfig,
    RobotReading,
    RunFrame,
)
from cotransport.services.fetch_bridge.safety import (
    CommandGuard,
    CommandRefusedError,
    EStopLatch,
    Watchdog,
)
from cotransport.services.sim.service import Simulator
from cotransport.spec import RunSpec
from cotransport.wire import auth, frames, keys
from cotransport.wire.frames import Frame
from cotransport.wire.messages import Contract, now_us

from .bridge_helpers import command_frame, setup_message

KIN = FetchKinematics()
ROBOT = "fetch0"
U_MAX = KIN.limits.u_max
CARRY_ARM = np.array(CARRY_POSTURE[1:])
#: How late a stop may come in these tests (s): room for a loaded machine's scheduling (a
#: stop is milliseconds late on a quiet one), still far below a stalled watchdog's seconds.
SLACK_S = 0.25
#: How long a test waits for an event that must come (s): it only bounds a hang.
PATIENCE_S = 10.0


def until(predicate: Any, timeout_s: float = PATIENCE_S) -> bool:
    """Whether ``predicate()`` became true within ``timeout_s`` (polled every 5 ms)."""
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


class MemoryRobot:
    """A robot in memory: the arm is where its last goal ends, the base integrates /cmd_vel.

    Every call is recorded with its time.monotonic() stamp.
    """

    def __init__(
        self,
        arm: FloatArray = CARRY_ARM,
        torso_m: float = 0.2,
        odom_xy: tuple[float, float] = (0.0, 0.0),
        yaw_rad: float = 0.0,
    ) -> None:
        self.lock = threading.Lock()
        self.arm = np.array(arm, dtype=np.float64)
        self.torso_m = torso_m
        self.xy = np.array(odom_xy, dtype=np.float64)
        self.yaw_rad = yaw_rad
        self.age_s = 0.0
        self.v = self.eta = 0.0
        self._since = time.monotonic()
        self.calls: list[tuple[float, str, tuple[Any, ...]]] = []

    def _integrate(self, now: float) -> None:
        dt, self._since = now - self._since, now
        heading = self.yaw_rad + 0.5 * self.eta * dt
        self.xy += self.v * dt * np.array([math.cos(heading), math.sin(heading)])
        self.yaw_rad = math.remainder(self.yaw_rad + self.eta * dt, 2.0 * math.pi)

    def read(self) -> RobotReading:
        with self.lock:
            self._integrate(time.monotonic())
            return RobotReading(
                self.xy.copy(), self.yaw_rad, self.arm.copy(), self.torso_m, self.age_s
            )

    def drive(self, v_mps: float, eta_radps: float) -> None:
        with self.lock:
            now = time.monotonic()
            self._integrate(now)
            self.v, self.eta = v_mps, eta_radps
            self.calls.append((now, "drive", (v_mps, eta_radps)))

    def arm_goal(self, positions: FloatArray, velocities: FloatArray, duration_s: float) -> None:
        with self.lock:
            self.arm = np.array(positions, dtype=np.float64)
            self.calls.append(
                (time.monotonic(), "goal", (np.array(positions), np.array(velocities), duration_s))
            )

    def cancel_arm(self) -> None:
        with self.lock:
            self.calls.append((time.monotonic(), "cancel", ()))

    def of(self, kind: str) -> list[tuple[float, tuple[Any, ...]]]:
        with self.lock:
            return [(t, args) for t, k, args in self.calls if k == kind]


class Outbox:
    """What the bridge published, decoded, by key."""

    def __init__(self) -> None:
        self.contract = Contract()
        self.cond = threading.Condition()
        self.states: list[dict[str, Any]] = []
        self.humans: list[dict[str, Any]] = []

    def __call__(self, key: str, payload: bytes, tag: bytes = b"") -> None:
        with self.cond:
            if key == keys.state(ROBOT):
                self.states.append(self.contract.decode_frame("robot_state", payload).lane(0))
            else:
                assert key == keys.human(ROBOT)
                frame = self.contract.decode_frame("human_observation", payload)
                self.humans.append(frame.lane(0))
            self.cond.notify_all()

    def has_state(self, step: int) -> bool:
        with self.cond:
            return any(s["step"] == step for s in self.states)

    def halt(self, timeout_s: float = PATIENCE_S) -> dict[str, Any] | None:
        """The first state that halts the run (whatever its step) within ``timeout_s``."""
        with self.cond:
            self.cond.wait_for(lambda: any("halt" in s for s in self.states), timeout_s)
            return next((s for s in self.states if "halt" in s), None)

    def state(
        self, step: int, timeout_s: float = PATIENCE_S, count: int = 1
    ) -> dict[str, Any] | None:
        """The ``count``-th state message of ``step`` within ``timeout_s``, else None."""
        with self.cond:
            self.cond.wait_for(
                lambda: sum(s["step"] == step for s in self.states) >= count, timeout_s
            )
            matching = [s for s in self.states if s["step"] == step]
            return matching[count - 1] if len(matching) >= count else None


class Harness:
    """A started bridge, its robot and what it published; messages in, as bytes."""

    def __init__(
        self, robot: MemoryRobot, tracker: HandleTracker | None = None, **config: Any
    ) -> None:
        self.robot = robot
        self.out = Outbox()
        self.contract = Contract()
        self.bridge = Bridge(
            robot, BridgeConfig(ROBOT, **config), self.out, kinematics=KIN, tracker=tracker
        )
        self.bridge.start()
        self.run_id = ""
        self.key = b""

    def setup(self, **fields: Any) -> dict[str, Any]:
        self.run_id = fields.pop("run_id", f"run-{time.monotonic_ns()}")
        setup = setup_message(ROBOT, self.run_id, **{"n_points": 30, **fields})
        reply = self.contract.decode(
            "setup_reply", self.bridge.handle_setup(self.contract.encode("run_setup", setup))
        )
        if reply["ok"]:
            self.key = bytes.fromhex(reply["run_key"])  # the planner's: it signs commands
        return reply

    def command(self, step: int, u: list[float] | FloatArray, **header: Any) -> float:
        sent = time.monotonic()
        payload = command_frame(self.contract, ROBOT, self.run_id, step, u, **header)
        self.bridge.handle_command(payload, None, auth.sign(self.key, payload))
        return sent

    def estop(
        self,
        engaged: bool,
        stamp_ns: int | None = None,
        authority: str = "",
        key: bytes | None = None,
    ) -> float:
        """Engage or release; as ``authority`` signed with ``key`` when given."""
        message: dict[str, Any] = {
            "robot": ROBOT,
            "engaged": engaged,
            "stamp_us": (time.time_ns() if stamp_ns is None else stamp_ns) // 1000,
            "reason": "test",
        }
        if authority:
            message["authority"] = authority
        payload = self.contract.encode("estop", message)
        sent = time.monotonic()
        self.bridge.handle_estop(payload, auth.sign(key, payload) if key else None)
        return sent


@pytest.fixture
def make() -> Iterator[Any]:
    harnesses: list[Harness] = []

    def factory(
        robot: MemoryRobot | None = None, tracker: HandleTracker | None = None, **config: Any
    ) -> Harness:
        harness = Harness(robot or MemoryRobot(), tracker, **config)
        harnesses.append(harness)
        return harness

    yield factory
    for harness in harnesses:
        harness.bridge.close()


def u_of(v: float = 0.0, eta: float = 0.0, **rates: float) -> list[float]:
    """A command from named arm rates (``pan``, ``lift``, ``roll``, ``elbow``, ...)."""
    names = ("pan", "lift", "upperarm", "elbow", "forearm", "wrist_flex", "wrist_roll")
    return [v, eta, *(rates.get(n, 0.0) for n in names)]


# ---------------------------------------------------------------------- clipping


def test_command_is_clipped_to_the_speed_limits_and_logged(
    make: Any, caplog: pytest.LogCaptureFixture
) -> None:
    h = make()
    assert h.setup()["ok"]
    with caplog.at_level(logging.WARNING, logger="cotransport.fetch_bridge"):
        h.command(0, u_of(v=3.0, eta=-10.0, pan=5.0, wrist_roll=-9.0, elbow=0.1))
        state = h.out.state(1)
    assert state is not None
    expected = u_of(v=U_MAX[0], eta=-U_MAX[1], pan=U_MAX[2], wrist_roll=-U_MAX[8], elbow=0.1)
    assert state["u_executed"] == pytest.approx(expected, abs=1e-12)
    (_, (v, eta)), *_ = h.robot.of("drive")
    assert (v, eta) == pytest.approx((U_MAX[0], -U_MAX[1]))
    (_, (target, rates, duration_s)), *_ = h.robot.of("goal")
    assert rates == pytest.approx(expected[2:])
    assert target == pytest.approx(CARRY_ARM + 0.1 * np.array(expected[2:]))
    assert duration_s == pytest.approx(0.1)
    clipped = [r.getMessage() for r in caplog.records if "clipped" in r.getMessage()]
    assert len(clipped) == 1
    for part in ("v +3 -> +1", "eta -10 -> -4.5", "shoulder_pan_joint +5 -> +1.256"):
        assert part in clipped[0]
    assert "elbow" not in clipped[0]  # within its limit, not reported
    assert h.bridge.counts["clipped"] == 1


def test_command_is_clipped_to_the_position_limits(make: Any) -> None:
    arm = CARRY_ARM.copy()
    arm[0] = 1.58  # shoulder pan, 0.0256 rad below its upper limit 1.6056
    arm[3] = -2.251  # elbow flex at its lower limit
    h = make(MemoryRobot(arm=arm), posture_tolerance_rad=10.0)
    assert h.setup()["ok"]
    h.command(0, u_of(pan=1.0, elbow=-1.0, lift=0.2))
    state = h.out.state(1)
    assert state is not None
    executed = state["u_executed"]
    assert executed[2] == pytest.approx((1.6056 - 1.58) / 0.1)  # just reaches the limit
    assert executed[5] == 0.0  # already at the limit: no motion past it
    assert executed[3] == pytest.approx(0.2)
    (_, (target, _, _)), *_ = h.robot.of("goal")
    lower, upper = KIN.limits.theta_lower[1:], KIN.limits.theta_upper[1:]
    assert np.all(target >= lower)
    assert np.all(target <= upper)
    assert target[0] == pytest.approx(1.6056)


def test_speed_scale_lowers_every_limit(make: Any) -> None:
    h = make(speed_scale=0.2)
    assert h.setup()["ok"]
    h.command(0, u_of(v=1.0, eta=-0.5, pan=1.0, lift=0.1))
    state = h.out.state(1)
    assert state is not None
    assert state["u_executed"] == pytest.approx(
        u_of(v=0.2 * U_MAX[0], eta=-0.5, pan=0.2 * U_MAX[2], lift=0.1)
    )


def test_arm_only_never_moves_the_base(make: Any, caplog: pytest.LogCaptureFixture) -> None:
    h = make(arm_only=True)
    assert h.setup()["ok"]
    with caplog.at_level(logging.WARNING, logger="cotransport.fetch_bridge"):
        h.command(0, u_of(v=0.5, eta=0.3, pan=0.2))
        state = h.out.state(1)
    assert state is not None
    assert state["u_executed"] == pytest.approx(u_of(pan=0.2))
    assert all(args == (0.0, 0.0) for _, args in h.robot.of("drive"))
    assert not [r for r in caplog.records if "clipped" in r.getMessage()]


def test_the_runs_actuators_are_applied_and_logged(
    make: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """With the Fetch's actuators the bridge projects a command as the sim does: 1 m/s from
    rest is 0.075 m/s after one period (0.75 m/s²), then 0.15; both are logged."""
    h = make()
    assert h.setup(actuators="fetch")["ok"]
    with caplog.at_level(logging.WARNING, logger="cotransport.fetch_bridge"):
        h.command(0, u_of(v=1.0))
        first = h.out.state(1)
        h.command(1, u_of(v=1.0))
        second = h.out.state(2)
    assert first is not None
    assert second is not None
    assert first["u_executed"] == pytest.approx(u_of(v=0.075))
    assert second["u_executed"] == pytest.approx(u_of(v=0.15))
    assert [args[0] for _, args in h.robot.of("drive")][:2] == pytest.approx([0.075, 0.15])
    assert len([r for r in caplog.records if "v +1 -> +0.075" in r.getMessage()]) == 1


def test_guard_settings_are_checked() -> None:
    with pytest.raises(ParameterError, match="speed_scale"):
        CommandGuard(KIN.limits, 0.1, speed_scale=0.0)
    with pytest.raises(ParameterError, match="speed_scale"):
        CommandGuard(KIN.limits, 0.1, speed_scale=1.5)
    with pytest.raises(ParameterError, match="watchdog_s"):
        Watchdog(0.0)


# ---------------------------------------------------------------------- refusal


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_guard_refuses_non_finite_commands(bad: float) -> None:
    guard = CommandGuard(KIN.limits, 0.1)
    u = np.array(u_of(pan=bad))
    with pytest.raises(CommandRefusedError, match="shoulder_pan_joint"):
        guard.check(u, np.array(CARRY_POSTURE))
    with pytest.raises(CommandRefusedError, match="shape"):
        guard.check(np.zeros(8), np.array(CARRY_POSTURE))
    theta = np.array(CARRY_POSTURE)
    theta[3] = bad
    with pytest.raises(CommandRefusedError, match="not finite"):
        guard.check(np.zeros(9), theta)


def test_non_finite_command_never_reaches_the_robot(
    make: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    h = make()
    assert h.setup()["ok"]
    # The frame decoder refuses NaN and infinities in a command ...
    for bad in (math.nan, math.inf, -math.inf, 1e308 * 10):
        h.bridge.handle_command(
            frames.pack(
                {"robot": ROBOT, "run_id": h.run_id, "step": 0, "stamp_us": 1, "lanes": 1},
                [("u", np.array([u_of(pan=bad)]))],
                lambda header: json.dumps(header).encode(),
            )
        )
    assert h.bridge.contract.rejected["command"] == 4
    # ... and should one get past it, the guard refuses it before the robot sees it.
    real_decode = h.bridge.contract.decode_frame

    def leaky_decode(kind: str, payload: bytes) -> Frame:
        decoded = real_decode(kind, payload)
        if kind == "command":
            return Frame(decoded.header, {"u": np.array([u_of(v=math.nan, pan=0.1)])})
        return decoded

    monkeypatch.setattr(h.bridge.contract, "decode_frame", leaky_decode)
    h.command(0, u_of(v=0.1))
    assert until(lambda: h.bridge.counts["refused"] >= 1)
    assert not h.out.has_state(1)
    drives = [args for _, args in h.robot.of("drive")]
    assert all(math.isfinite(x) for args in drives for x in args)
    assert not h.robot.of("goal") or all(
        np.all(np.isfinite(a[0])) and np.all(np.isfinite(a[1])) for _, a in h.robot.of("goal")
    )
    assert h.bridge.counts["refused"] == 1


def test_non_finite_measurements_are_not_published(make: Any) -> None:
    robot = MemoryRobot()
    h = make(robot)
    assert h.setup()["ok"]
    h.command(0, u_of(v=0.1))
    assert h.out.state(1) is not None
    with robot.lock:
        robot.arm[2] = math.nan  # a broken encoder
    h.command(1, u_of(v=0.1))
    assert until(lambda: h.robot.of("cancel"))  # stopped, with no finite place to hold
    assert [s["step"] for s in h.out.states] == [0, 1]
    # The robot was stopped: zero speed, and the arm cancelled (no finite place to hold).
    assert h.robot.of("drive")[-1][1] == (0.0, 0.0)
    assert h.robot.of("cancel")


def test_stale_measurements_refuse_setup(make: Any) -> None:
    robot = MemoryRobot()
    robot.age_s = 2.0
    reply = make(robot).setup()
    assert not reply["ok"]
    assert "old" in reply["error"]


@pytest.mark.parametrize(
    ("robot", "needle"),
    [
        (MemoryRobot(torso_m=0.05), "torso"),
        (MemoryRobot(arm=CARRY_ARM + np.array([0, 0, 0, 0.3, 0, 0, 0])), "elbow_flex_joint"),
    ],
)
def test_setup_refused_away_from_the_carry_posture(
    make: Any, robot: MemoryRobot, needle: str
) -> None:
    reply = make(robot).setup()
    assert not reply["ok"]
    assert needle in reply["error"]


# ---------------------------------------------------------------------- watchdog


@pytest.mark.parametrize("watchdog_s", [0.25, 0.6])
def test_watchdog_stops_the_base_and_holds_the_arm(make: Any, watchdog_s: float) -> None:
    h = make(watchdog_s=watchdog_s)
    assert h.setup()["ok"]
    sent = h.command(0, u_of(v=0.3, eta=0.2, pan=0.4))
    assert h.out.state(1) is not None
    assert until(lambda: len(h.robot.of("drive")) >= 2)  # the watchdog's stop
    drives = h.robot.of("drive")
    goals = h.robot.of("goal")
    assert [args for _, args in drives] == [(0.3, 0.2), (0.0, 0.0)]
    t_stop = drives[1][0]
    assert watchdog_s <= t_stop - drives[0][0] <= watchdog_s + SLACK_S
    assert t_stop - sent >= watchdog_s
    # The hold: a goal at the arm's current positions, at rest, sent with the zero Twist.
    assert len(goals) == 2
    t_hold, (hold, rates, _) = goals[1]
    assert abs(t_hold - t_stop) < SLACK_S
    assert hold == pytest.approx(CARRY_ARM + 0.1 * np.array(u_of(pan=0.4)[2:]))
    assert rates == pytest.approx(np.zeros(7))
    assert h.bridge.counts["watchdog"] == 1


def test_watchdog_is_quiet_while_commands_flow(make: Any) -> None:
    h = make()
    assert h.setup(n_points=21)["ok"]
    for t in range(20):
        h.command(t, u_of(v=0.2, pan=0.05))
        assert h.out.state(t + 1) is not None
        time.sleep(0.02)  # a planner taking its time, well inside the watchdog
    assert h.bridge.counts["watchdog"] == 0
    # The run's end stops the robot at once, not the watchdog.
    drives = [args for _, args in h.robot.of("drive")]
    assert drives == [(0.2, 0.0)] * 20 + [(0.0, 0.0)]


def test_watchdog_unit() -> None:
    dog = Watchdog(0.25)
    assert not dog.expired(100.0)  # never fed: nothing moves
    dog.feed(10.0)
    assert not dog.expired(10.25)
    assert dog.expired(10.2501)
    dog.disarm()
    assert not dog.expired(20.0)


# ---------------------------------------------------------------------- e-stop


def test_estop_latches_until_released(make: Any) -> None:
    h = make()
    assert h.setup()["ok"]
    h.command(0, u_of(v=0.3, pan=0.2))
    assert h.out.state(1) is not None
    engaged_at = time.time_ns()
    t_engage = h.estop(True, engaged_at)
    # Stopped at once: zero Twist and a hold goal, in the e-stop's own call.
    (t_zero, zero), *_ = [(t, a) for t, a in h.robot.of("drive") if t >= t_engage]
    assert zero == (0.0, 0.0)
    assert t_zero - t_engage < SLACK_S
    assert any(t >= t_engage and not np.any(a[1]) for t, a in h.robot.of("goal"))
    moves_before = len(h.robot.of("drive"))

    assert not moves(h, 1)  # refused
    h.estop(False, engaged_at - 1)  # a release older than the engagement
    assert not moves(h, 1)  # still refused
    assert len(h.robot.of("drive")) == moves_before, "nothing moved while engaged"
    assert h.bridge.estop.engaged

    h.estop(False)  # stamped now: after the engagement arrived
    h.command(1, u_of(v=0.3))
    state = h.out.state(2)
    assert state is not None
    assert state["u_executed"][0] == pytest.approx(0.3)
    assert h.bridge.counts["refused"] == 2


@pytest.mark.parametrize(
    "payload",
    [
        b'{"robot": "fetch0", "engaged": false, "engaged": true, "stamp_us": 1}',
        b'{"robot": "fetch0", "engaged": true, "engaged": false, "stamp_us": 1}',
        b'{"robot": "other", "engaged": true, "robot": "fetch0", "stamp_us": 1}',
    ],
)
def test_an_estop_with_a_name_given_twice_stops_the_robot(make: Any, payload: bytes) -> None:
    """The contract refuses a name given twice (readers disagree on which counts); an
    e-stop engages if either reading of it would."""
    h = make()
    assert h.setup()["ok"]
    h.command(0, u_of(v=0.3))
    assert h.out.state(1) is not None
    h.bridge.handle_estop(payload, None)
    assert h.bridge.estop.engaged
    assert h.robot.of("drive")[-1][1] == (0.0, 0.0)
    assert not moves(h, 1)


def test_estop_in_a_realtime_run_stops_every_period(make: Any) -> None:
    h = make()
    assert h.setup(clock="realtime", n_points=40)["ok"]
    assert h.out.state(0) is not None
    h.estop(True)
    for t in range(1, 6):
        if h.out.state(t - 1) is not None:
            h.command(t - 1, u_of(v=0.3))
    state = h.out.state(5)
    assert state is not None  # the clock goes on ...
    assert all(s["u_executed"] == [0.0] * 9 for s in h.out.states)  # ... the robot does not
    assert all(args == (0.0, 0.0) for _, args in h.robot.of("drive"))


def test_estop_latch_unit() -> None:
    now = 10**18
    latch = EStopLatch()
    latch.engage(now + 10**12, "a", now + 100)  # dated when it arrives, not by its stamp
    assert latch.stamp_ns == now + 100
    latch.engage(now + 50, "b", now + 150)
    assert not latch.release(now + 149, now + 200)  # before the newest engagement arrived
    assert latch.engaged
    assert latch.release(now + 150, now + 200)
    assert not latch.engaged


def test_estop_stamps_are_read_against_the_robots_clock() -> None:
    """Forged stamps: a release stamped 2**63 - 1 does not clear an engagement, and an
    engagement stamped 10**30 or 0 is dated by the robot's clock, so the operator's next
    release clears it and no older release does."""
    now = time.time_ns()
    latch = EStopLatch()
    latch.engage(now, "operator", now)
    at = now + 1  # the release arrives
    for forged in (2**63 - 1, at + latch.window_ns + 1, 0, now - 1):
        assert not latch.release(forged, at)
        assert latch.engaged
    for stamp in (10**30, 0):
        latch = EStopLatch()
        latch.engage(stamp, "forged", now)  # engages: stopping is never refused
        assert latch.engaged
        assert latch.stamp_ns == now
        assert not latch.release(now - 1_000_000, now + 1_000_000)  # from before it
        assert latch.release(now + 1_000_000, now + 1_000_000)


def test_a_release_recorded_off_the_bus_is_refused_when_sent_again() -> None:
    """Replays within the window: an operator's signed release, recorded and sent again
    after a new engagement (anyone's, or the operator's own from a console whose clock is
    2 s ahead of the robot's), clears nothing."""
    now = time.time_ns()
    s = 1_000_000_000
    latch = EStopLatch(signed_only=True)
    latch.engage(now, "alice", now, "alice")
    recorded = now + 2 * s  # alice's console runs 2 s ahead
    assert latch.release(recorded, now + s // 10, "alice")
    latch.engage(recorded + s // 2, "alice again", now + s // 2, "alice")
    assert not latch.release(recorded, now + s, "alice")  # the recorded one, sent again
    assert latch.engaged
    latch.engage(0, "a button with no clock", now + 3 * s)
    assert not latch.release(recorded, now + 3 * s, "alice")
    assert latch.release(now + 4 * s, now + 4 * s, "alice")  # alice's next one
    assert not latch.engaged


OPERATORS = {"alice": auth.new_key(), "bob": auth.new_key()}


def moves(h: Harness, step: int) -> bool:
    """Whether a command for ``step`` is executed (the next state comes), or refused (the
    bridge counts it): whichever happens, waited for."""
    refused = h.bridge.counts["refused"]
    h.command(step, u_of(pan=0.1))
    assert until(lambda: h.bridge.counts["refused"] > refused or h.out.has_state(step + 1))
    return h.out.has_state(step + 1)


def test_estop_is_released_by_the_operator_who_engaged_it(make: Any) -> None:
    h = make(estop_keys=OPERATORS)
    assert h.setup()["ok"]
    assert moves(h, 0)
    h.estop(True, authority="alice", key=OPERATORS["alice"])
    assert h.bridge.estop.holders == {"alice"}
    attempts: list[dict[str, Any]] = [
        {},  # unsigned, nobody named
        {"authority": "alice"},  # names alice, not signed
        {"authority": "alice", "key": OPERATORS["bob"]},  # signed by someone else
        {"authority": "bob", "key": OPERATORS["bob"]},  # a real operator, not the engaging one
        {"authority": "mallory", "key": auth.new_key()},  # not an operator
    ]
    for attempt in attempts:
        h.estop(False, **attempt)
        assert h.bridge.estop.engaged, attempt
        assert not moves(h, 1), attempt
    assert h.bridge.counts["release_refused"] == len(attempts)
    h.estop(False, authority="alice", key=OPERATORS["alice"])
    assert moves(h, 1)


def test_estop_held_by_two_operators_needs_both(make: Any) -> None:
    h = make(estop_keys=OPERATORS)
    assert h.setup()["ok"]
    h.estop(True, authority="alice", key=OPERATORS["alice"])
    h.estop(True, authority="bob", key=OPERATORS["bob"])
    h.estop(False, authority="alice", key=OPERATORS["alice"])
    assert h.bridge.estop.engaged
    assert h.bridge.estop.holders == {"bob"}
    assert not moves(h, 0)
    h.estop(False, authority="bob", key=OPERATORS["bob"])
    assert moves(h, 0)


def test_anyones_estop_engages_and_any_operator_releases_it(make: Any) -> None:
    """Stopping is never refused (an unsigned or forged engagement stops the robot); with
    operator keys only an operator's signed release lets it move again."""
    h = make(estop_keys=OPERATORS)
    assert h.setup()["ok"]
    h.estop(True, authority="alice")  # forged: names alice, unsigned
    assert h.bridge.estop.engaged
    assert not h.bridge.estop.holders
    assert not moves(h, 0)
    h.estop(False)
    assert not moves(h, 0)
    h.estop(False, authority="bob", key=OPERATORS["bob"])
    assert moves(h, 0)


@pytest.mark.parametrize(
    "malformed",
    [{"reason": "x" * 501}, {"extra": 1}, {"stamp_us": -1}, {"authority": "a" * 65}],
    ids=["long reason", "extra field", "negative stamp", "long authority"],
)
def test_an_engagement_that_breaks_the_contract_still_stops(
    make: Any, malformed: dict[str, Any]
) -> None:
    h = make(estop_keys=OPERATORS)
    assert h.setup()["ok"]
    assert moves(h, 0)
    message = {"robot": ROBOT, "engaged": True, "stamp_us": now_us(), **malformed}
    h.bridge.handle_estop(json.dumps(message).encode())
    assert h.bridge.estop.engaged
    assert not moves(h, 1)
    h.bridge.handle_estop(json.dumps({**message, "engaged": False}).encode())  # no release
    assert h.bridge.estop.engaged


def test_a_release_stamped_ahead_locks_no_one_out(make: Any) -> None:
    """Without operator keys: a release stamped 29 s ahead of the robot's clock is refused
    and leaves no mark; one 4 s ahead (a fast console) is taken; and the honest release
    after each next engagement is taken too, not refused as older than the forged stamp."""
    s = 1_000_000_000
    h = make()
    assert h.setup()["ok"]
    h.estop(True)
    h.estop(False, stamp_ns=time.time_ns() + 29 * s)
    assert h.bridge.estop.engaged  # too far ahead
    assert not moves(h, 0)
    h.estop(False)  # the operator's, stamped now
    assert moves(h, 0)
    h.estop(True)
    h.estop(False, stamp_ns=time.time_ns() + 4 * s)
    assert not h.bridge.estop.engaged  # anyone may release without keys
    h.estop(True)
    h.estop(False)  # stamped before the 4 s stamp: taken all the same
    assert not h.bridge.estop.engaged
    assert moves(h, 1)
    assert h.bridge.counts["release_refused"] == 1


def test_without_operator_keys_anyone_releases(make: Any) -> None:
    h = make()
    assert h.setup()["ok"]
    h.estop(True, authority="alice", key=OPERATORS["alice"])  # unknown here: anyone's
    h.estop(False)
    assert moves(h, 0)


# ---------------------------------------------------------------------- protocol and frame


def test_repeated_command_republishes_the_current_state(make: Any) -> None:
    h = make()
    assert h.setup()["ok"]
    h.command(0, u_of(v=0.2))
    first = h.out.state(1)
    h.command(0, u_of(v=0.2))  # the planner missed state 1 and asks again
    again = h.out.state(1, count=2)
    assert first is not None
    assert again is not None
    assert (again["theta"], again["base_xy"]) == (first["theta"], first["base_xy"])
    assert len(h.robot.of("drive")) == 1, "a repeat must not move the robot again"
    assert [s["step"] for s in h.out.humans] == [0, 1, 1]


def test_run_frame_starts_at_the_origin_and_unwraps_yaw() -> None:
    def reading(x: float, y: float, yaw: float) -> RobotReading:
        return RobotReading(np.array([x, y]), yaw, CARRY_ARM, 0.2, 0.0)

    frame = RunFrame(reading(2.0, 1.0, 3.0))
    base, theta = frame.express(reading(2.0, 1.0, 3.0))
    assert base == pytest.approx([0.0, 0.0])
    assert theta[0] == 0.0
    # One metre along the start heading is one metre ahead in the run frame.
    base, _ = frame.express(reading(2.0 + math.cos(3.0), 1.0 + math.sin(3.0), 3.0))
    assert base == pytest.approx([1.0, 0.0])
    # Turning left through +π: odometry wraps to -π, φ keeps growing.
    phis = [frame.express(reading(2.0, 1.0, math.remainder(3.0 + k * 0.2, 2 * math.pi)))[1][0]
            for k in range(1, 6)]  # fmt: skip
    assert phis == pytest.approx([0.2 * k for k in range(1, 6)])


def test_state_zero_matches_the_sim_from_any_odometry_pose(make: Any) -> None:
    h = make(MemoryRobot(odom_xy=(5.0, -3.0), yaw_rad=-2.5))
    assert h.setup()["ok"]
    state = h.out.state(0)
    assert state is not None
    assert state["base_xy"] == [0.0, 0.0]
    assert state["theta"] == list(CARRY_POSTURE)
    start = KIN.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    assert state["ee_pose"] == pytest.approx(start.tolist(), abs=1e-12)


def test_human_is_simulated_exactly_as_the_sim_does(make: Any) -> None:
    setup: dict[str, Any] = {"trajectory": "B", "q": 0.7, "seed": 4, "trial": 9, "n_points": 60}
    h = make()
    assert h.setup(**setup)["ok"]
    bridge_path = h.bridge.run.human if h.bridge.run is not None else None
    # The sim, publishing to nobody.
    sim = Simulator(Contract(), lambda key, payload, tag: None)
    trial = setup.pop("trial")
    sim_run = sim._start(RunSetup(ROBOT, "x", [trial], RunSpec(**setup)))
    sim.close()
    assert bridge_path is not None
    np.testing.assert_array_equal(bridge_path, sim_run.human)


# ---------------------------------------------------------------------- a tracked human

TRACKED: dict[str, Any] = {"human": "tracked", "reference": "predicted", "algorithms": ["PO-HU"]}


def quaternion_z(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def test_a_tracker_decides_which_runs_the_bridge_takes(make: Any) -> None:
    tracked = make(tracker=HandleTracker())
    assert "follows a tracked person" in tracked.setup()["error"]
    untracked = make()
    assert "no handle tracker for robot fetch0" in untracked.setup(**TRACKED)["error"]
    assert "no handle pose in frame 'world' has come" in tracked.setup(**TRACKED)["error"]


def test_the_tracked_handle_is_published_in_the_run_frame(make: Any) -> None:
    """The robot stands at odometry (1, 2), yaw 0.5: the handle at its gripper, given in
    the odometry frame, is the gripper's pose in the run's frame (base at the origin)."""
    robot = MemoryRobot(odom_xy=(1.0, 2.0), yaw_rad=0.5)
    tracker = HandleTracker()
    h = make(robot, tracker=tracker)
    gripper_odom = KIN.ee_pose(np.array([1.0, 2.0]), np.r_[0.5, CARRY_ARM])
    assert tracker.offer("world", gripper_odom[:3].tolist(), quaternion_z(gripper_odom[5])) == ""
    assert h.setup(**TRACKED)["ok"]
    gripper_run = KIN.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    (human,) = h.out.humans
    assert human["pose"] == pytest.approx(gripper_run.tolist(), abs=1e-9)


def test_a_quiet_tracker_stops_the_robot_latches_and_halts_the_run(make: Any) -> None:
    """The tracker is fed (every 20 ms) until the run is moving, however long its setup
    takes on a loaded machine, then falls quiet."""
    tracker = HandleTracker(limits=TrackerLimits(stale_s=0.2))
    h = make(tracker=tracker)
    gripper = KIN.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    feeding, offered, refused = threading.Event(), [0.0], []

    def offer() -> None:
        # read before the offer, at most the pose's own stamp: the stop's lower bound holds
        offered[0] = time.monotonic()
        why = tracker.offer("world", gripper[:3].tolist(), quaternion_z(gripper[5]))
        if why:
            refused.append(why)

    def feed() -> None:
        while feeding.is_set():
            time.sleep(0.02)
            offer()

    offer()
    feeding.set()
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        assert h.setup(**TRACKED)["ok"]
        h.command(0, u_of(v=0.2))  # moving, and the watchdog fed by the next command
        assert h.out.state(1) is not None
    finally:
        feeding.clear()
        feeder.join(5.0)  # its last offer made
    assert not refused
    last_pose = offered[0]
    h.command(1, u_of(v=0.2))
    halt = h.out.halt()  # at whatever step the run is when the handle's pose is 0.2 s old
    assert halt is not None
    assert halt["halt"].startswith("tracker: no handle pose for 0.2")
    stops = [t for t, (v, eta) in h.robot.of("drive") if v == 0.0 and eta == 0.0]
    assert stops
    assert 0.2 <= stops[0] - last_pose <= 0.2 + SLACK_S
    assert h.bridge.estop.engaged  # latched: the tracker's return releases nothing
    assert tracker.offer("world", gripper[:3].tolist(), quaternion_z(gripper[5])) == ""
    assert h.bridge.estop.engaged
    h.estop(False)
    assert not h.bridge.estop.engaged


class StallingOutbox(Outbox):
    """Blocks the first publish of state 1 for ``stall_s`` (a congested link: the control
    keys' publishers block), calling ``on_stall`` as it starts."""

    def __init__(self, stall_s: float, on_stall: Any) -> None:
        super().__init__()
        self.stall_s, self.on_stall, self.stalled = stall_s, on_stall, False

    def __call__(self, key: str, payload: bytes, tag: bytes = b"") -> None:
        if key == keys.state(ROBOT) and not self.stalled and b'"step":1' in payload:
            self.stalled = True
            self.on_stall()
            time.sleep(self.stall_s)
        super().__call__(key, payload, tag)


@pytest.mark.parametrize("tracked", [False, True])
def test_a_stalled_publish_holds_up_neither_the_watchdog_nor_the_tracker_stop(
    tracked: bool,
) -> None:
    """State 1's publish blocks for 1.5 s (the run's lock held) just as the tracker goes
    quiet: the base stops by the watchdog's time all the same, tracked or not."""
    gripper = KIN.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    feeding = threading.Event()
    feeding.set()
    tracker = HandleTracker(limits=TrackerLimits(stale_s=0.15)) if tracked else None

    def feed() -> None:
        assert tracker is not None
        while feeding.is_set():
            tracker.offer("world", gripper[:3].tolist(), quaternion_z(gripper[5]))
            time.sleep(0.01)

    robot = MemoryRobot()
    out = StallingOutbox(1.5, feeding.clear)
    bridge = Bridge(robot, BridgeConfig(ROBOT), out, kinematics=KIN, tracker=tracker)
    bridge.start()
    contract = Contract()
    try:
        if tracked:
            threading.Thread(target=feed, daemon=True).start()
            assert until(lambda: tracker is not None and not tracker.lost())  # a first pose
        fields: dict[str, Any] = {"n_points": 30, **(TRACKED if tracked else {})}
        setup = setup_message(ROBOT, "stall", **fields)
        reply = contract.decode(
            "setup_reply", bridge.handle_setup(contract.encode("run_setup", setup))
        )
        assert reply["ok"], reply
        payload = command_frame(contract, ROBOT, "stall", 0, u_of(v=0.3))
        sent = time.monotonic()
        bridge.handle_command(payload, None, auth.sign(bytes.fromhex(reply["run_key"]), payload))
        assert until(lambda: any(args == (0.0, 0.0) for _, args in robot.of("drive")))
        stops = [t - sent for t, (v, eta) in robot.of("drive") if v == 0.0 and eta == 0.0]
        print(f"tracked={tracked}: the first zero Twist {stops[0]:.3f} s after the command")
        assert stops[0] < 0.25 + SLACK_S + 0.1  # the watchdog's 0.25 s (or the tracker's)
        if tracked:  # the watchdog may stop the base first; the tracker's latch follows
            assert until(lambda: bridge.estop.engaged and out.halt() is not None)
            halt = out.halt()
            assert halt is not None
            assert halt["halt"].startswith("tracker: no handle pose")
    finally:
        feeding.clear()
        bridge.close()
