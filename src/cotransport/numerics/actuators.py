"""Actuators: what stands between a command u = [v, η, 7 joint rates] and the motion.

The paper's robot is ideal: a command within the speed limits is executed at once and
exactly (:data:`IDEAL`, the default, which changes nothing). The real Fetch is not (its
controllers, as fetch_ros and robot_controllers publish them); :data:`FETCH` models it:

* **wheels**: each wheel's rim turns at most ``wheel_speed`` (17.4 rad/s × 0.0605 m), the
  wheels ``track`` apart, so |v| + |η|·track/2 ≤ wheel_speed: a rhombus in (v, η);
* **speed caps**: v ≤ 1.0 m/s and η ≤ 4.5 rad/s (the base controller's), and MoveIt's arm
  limits, below the URDF's;
* **accelerations**: the command stream changes by at most a·τ per period (the base
  controller's 0.75 m/s² and 3.0 rad/s², MoveIt's for the arm);
* **latency**: a command takes effect ``latency_steps`` periods after it is sent;
* **lag**: the velocity follows the command with a first-order lag of time constant
  ``lag_s``.

:meth:`Actuators.limit` is the feasible projection, the same on the robot side (both
backends, the bridge) and in the planner, which sends only feasible commands. What it
changes, and why:

* the base's (v, η) is scaled, never clipped axis by axis: clipping v alone changes the
  curvature η/v, so the base would leave the arc the planner chose; scaling keeps the arc
  and slows along it (as the Fetch's base controller does when a wheel saturates);
* the base's acceleration moves (v, η) from the previous command towards the new one along
  the straight line between them, as far as the limits allow: the direction of the change
  is kept, and the result stays in the (convex) wheel rhombus;
* each arm joint is its own actuator with its own limits, a box per joint, for which
  clipping each joint is the Euclidean projection;
* position limits, speed caps and wheels are hard and win over an acceleration limit that
  cannot be met (a state outside its limits, say): whatever arrives, the result is finite
  and within them.

:class:`Motion` is the latency and the lag, in simulation only: on the real robot they are
its physics.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import ParameterError
from cotransport.numerics.kinematics import N_INPUT, Limits
from cotransport.numerics.robots import FETCH_ROBOT, BaseType, Robot

#: Coordinate-descent sweeps of :meth:`Actuators.nearest`.
NEAREST_SWEEPS = 4


@dataclass(frozen=True)
class Actuators:
    """Limits and dynamics of a robot's actuators; None (or 0) leaves one out.

    Attributes:
        name: What the set is called in results (``ideal``, ``fetch``, ``custom``).
        wheel_speed: Largest rim speed of a wheel (m/s).
        track: Distance between the wheels (m).
        speed: (9,) speed caps of u (m/s, rad/s), beside the model file's.
        acceleration: (9,) largest change of each entry of u per second (m/s², rad/s²).
        latency_steps: Control periods between a command and its effect.
        lag_s: Time constant of the velocity's first-order lag (s).
    """

    name: str = "ideal"
    wheel_speed: float | None = None
    track: float = FETCH_ROBOT.track_m or 0.0
    speed: tuple[float, ...] | None = None
    acceleration: tuple[float, ...] | None = None
    latency_steps: int = 0
    lag_s: float = 0.0

    @property
    def ideal(self) -> bool:
        """Whether commands are executed at once and exactly (the paper's robot)."""
        return (
            self.wheel_speed is None
            and self.speed is None
            and self.acceleration is None
            and self.latency_steps == 0
            and self.lag_s == 0.0
        )

    def check_fits(self, robot: Robot) -> None:
        """Raises ParameterError where this model cannot act on ``robot``'s u: speed caps or
        accelerations sized for another robot's inputs, or a base other than the
        differential one whose wheels it models. Ideal actuators fit every robot."""
        if self.ideal:
            return
        name, n = robot.description.name, robot.n_input
        if robot.description.base is not BaseType.DIFFERENTIAL:
            raise ParameterError(
                "actuators", f"ideal for the {name}'s {robot.description.base.value} base "
                "(the models are a differential base's)", self.name,
            )  # fmt: skip
        for field_name in ("speed", "acceleration"):
            values = getattr(self, field_name)
            if values is not None and len(values) != n:
                raise ParameterError(
                    f"actuators.{field_name}", f"{n} entries, one per input of the {name}'s u",
                    f"{len(values)} entries",
                )  # fmt: skip

    def lag_gain(self, dt_s: float) -> float:
        """α: the share of the gap to its command a velocity closes in one period."""
        return 1.0 if self.lag_s == 0.0 else 1.0 - math.exp(-dt_s / self.lag_s)

    def bounds(
        self, theta: FloatArray, limits: Limits, dt_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """Per entry of u (lanes, 9), the interval the hard limits allow on its own: the
        speed caps, and for the arm the position limits within one period. The base's
        wheel rhombus couples v and η and is applied on top (:meth:`_scaled`)."""
        caps = limits.u_max if self.speed is None else np.minimum(self.speed, limits.u_max)
        arm_low, arm_high = limits.rate_bounds(theta, dt_s)  # within the model file's caps
        lanes = len(theta)
        low = np.concatenate(
            [np.broadcast_to(-caps[:2], (lanes, 2)), np.clip(arm_low[:, 1:], -caps[2:], caps[2:])],
            axis=1,
        )
        high = np.concatenate(
            [np.broadcast_to(caps[:2], (lanes, 2)), np.clip(arm_high[:, 1:], -caps[2:], caps[2:])],
            axis=1,
        )
        lost = ~np.isfinite(theta[:, 0])
        if lost.any():  # the heading is unknown: do not turn
            high[lost, 1] = low[lost, 1] = 0.0
        return low, high

    def _scaled(self, base: FloatArray, high: FloatArray) -> FloatArray:
        """(v, η) (lanes, 2) scaled into its caps ±high and the wheel rhombus: the base
        keeps its arc (curvature η/v) and slows along it. An entry whose cap is 0 (the
        heading unknown) is 0."""
        base = np.where(high > 0.0, base, 0.0)
        base = base / np.maximum(np.abs(base).max(axis=1) / 1e6, 1.0)[:, None]  # no overflow
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            over = np.where(high > 0.0, np.abs(base) / high, 0.0).max(axis=1)
            if self.wheel_speed is not None:
                rim = np.abs(base[:, 0]) + 0.5 * self.track * np.abs(base[:, 1])
                over = np.maximum(over, rim / self.wheel_speed)
        return base / np.maximum(over, 1.0)[:, None]

    def _start(
        self, u: FloatArray, previous: FloatArray, theta: FloatArray, limits: Limits, dt_s: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """u and the previous command made finite, the hard bounds, the previous base
        command scaled into the rhombus (so the line from it stays inside)."""
        theta = np.asarray(theta, dtype=np.float64)
        low, high = self.bounds(theta, limits, dt_s)
        big = np.finfo(np.float64).max
        target = np.nan_to_num(np.asarray(u, dtype=np.float64), nan=0.0, posinf=big, neginf=-big)
        prev = np.nan_to_num(
            np.asarray(previous, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0
        )
        prev[:, :2] = self._scaled(prev[:, :2], high[:, :2])
        return target, prev, low, high

    def hard_limit(
        self, u: FloatArray, theta: FloatArray, limits: Limits, dt_s: float
    ) -> FloatArray:
        """u (lanes, 9) within the position limits, speed caps and wheels (no acceleration
        limit): the set every command ends in; finite whatever u and θ hold."""
        theta = np.asarray(theta, dtype=np.float64)
        low, high = self.bounds(theta, limits, dt_s)
        big = np.finfo(np.float64).max
        out = np.nan_to_num(np.asarray(u, dtype=np.float64), nan=0.0, posinf=big, neginf=-big)
        out[:, :2] = self._scaled(out[:, :2], high[:, :2])
        out[:, 2:] = np.clip(out[:, 2:], low[:, 2:], high[:, 2:])
        return out

    def limit(
        self, u: FloatArray, previous: FloatArray, theta: FloatArray, limits: Limits, dt_s: float
    ) -> FloatArray:
        """The feasible command nearest in the sense above to ``u`` (lanes, 9), given the
        previous command taken (lanes, 9) and the state θ (lanes, 8); finite whatever they
        hold."""
        if self.acceleration is None:
            return self.hard_limit(u, theta, limits, dt_s)
        return self._limited(*self._start(u, previous, theta, limits, dt_s), dt_s)

    def _limited(
        self, target: FloatArray, prev: FloatArray, low: FloatArray, high: FloatArray, dt_s: float
    ) -> FloatArray:
        """:meth:`limit` of what :meth:`_start` made of its arguments."""
        assert self.acceleration is not None
        step = np.asarray(self.acceleration) * dt_s
        out = np.empty_like(target)
        # the base: on its arc within the hard limits, then along the straight line from the
        # previous command as far as the acceleration allows (inside: the set is convex)
        base = self._scaled(target[:, :2], high[:, :2])
        change = base - prev[:, :2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            reach = np.where(np.abs(change) > step[:2], step[:2] / np.abs(change), 1.0)
        out[:, :2] = prev[:, :2] + change * reach.min(axis=1, keepdims=True)
        # each arm joint: its reachable rates, and the hard box wins where they do not meet
        arm = np.clip(target[:, 2:], prev[:, 2:] - step[2:], prev[:, 2:] + step[2:])
        out[:, 2:] = np.clip(arm, low[:, 2:], high[:, 2:])
        return out

    def nearest(
        self,
        u: FloatArray,
        metric: FloatArray,
        previous: FloatArray,
        theta: FloatArray,
        limits: Limits,
        dt_s: float,
        sweeps: int = NEAREST_SWEEPS,
    ) -> FloatArray:
        """The feasible command nearest to ``u`` in the metric (lanes, 9, 9) of a cost
        (the planner's: R + BᵀQB, so that where one actuator cannot follow, the others make
        up for it). Coordinate descent from :meth:`limit`'s answer, every iterate feasible;
        the wheel rhombus couples v and η, so each is bounded given the other."""
        if self.acceleration is None:
            out = self.hard_limit(u, theta, limits, dt_s)
            target, _, low, high = self._start(u, previous, theta, limits, dt_s)
        else:  # and the interval each entry can reach
            target, prev, low, high = self._start(u, previous, theta, limits, dt_s)
            out = self._limited(target, prev, low, high, dt_s)
            step = np.asarray(self.acceleration) * dt_s
            low, high = np.clip(prev - step, low, high), np.clip(prev + step, low, high)
        low, high = np.minimum(low, out), np.maximum(high, out)  # the start is inside
        target = np.clip(target, -1e6, 1e6)  # the metric of a huge target overflows
        # rows are entries, columns lanes (contiguous); the gradient M(x − target) is kept
        # up to date as each entry moves, one column of M at a time
        x, low, high = out.T.copy(), low.T.copy(), high.T.copy()
        columns = np.ascontiguousarray(metric.transpose(2, 1, 0))  # [i] = M[:, :, i]ᵀ
        gradient = (metric @ (out - target)[:, :, None])[:, :, 0].T.copy()
        diagonal = np.einsum("lii->il", metric)
        half_track = 0.5 * self.track
        rim = np.inf if self.wheel_speed is None else self.wheel_speed
        for _ in range(sweeps):
            for i in range(len(x)):
                lo, hi = low[i], high[i]
                if i == 0:  # the rhombus |v| + |η|·track/2 ≤ rim, given the other entry
                    room = rim - half_track * np.abs(x[1])
                    lo, hi = np.maximum(lo, -room), np.minimum(hi, room)
                elif i == 1:
                    room = (rim - np.abs(x[0])) / half_track
                    lo, hi = np.maximum(lo, -room), np.minimum(hi, room)
                moved = np.clip(x[i] - gradient[i] / diagonal[i], lo, np.maximum(lo, hi))
                gradient += columns[i] * (moved - x[i])
                x[i] = moved
        return x.T.copy()


def robot_actuators(robot: Robot) -> Actuators:
    """A robot's actuators, from its description: its wheels, the controllers' speed caps
    and accelerations, its latency and lag."""
    d = robot.description
    return Actuators(
        name=d.name,
        wheel_speed=robot.wheel_speed_m_s,
        track=robot.track_m or 0.0,
        speed=d.speed_caps,
        acceleration=d.acceleration,
        latency_steps=d.latency_steps,
        lag_s=d.lag_s,
    )


#: The paper's robot: every command within the model file's limits, at once and exactly.
IDEAL = Actuators()
#: The Fetch (fetch_ros, robot_controllers; its record in numerics/robots.py): the base
#: controller's wheels, caps and accelerations, MoveIt's arm limits (upperarm and forearm
#: roll: MoveIt's defaults), one period of latency and a 50 ms lag (assumed, not measured).
FETCH = robot_actuators(FETCH_ROBOT)
PRESETS = {a.name: a for a in (IDEAL, FETCH)}


@dataclass
class Motion:
    """The latency and lag of a batch of lanes' actuators: what velocity each period gets.

    ``advance(command)`` queues a command taken now and returns the velocity of this
    period: the command of ``latency_steps`` periods ago, through the lag.
    """

    actuators: Actuators
    lanes: int
    dt_s: float
    n_input: int = N_INPUT
    velocity: FloatArray = field(init=False)
    queue: deque[FloatArray] = field(init=False)

    def __post_init__(self) -> None:
        self.velocity = np.zeros((self.lanes, self.n_input))
        self.queue = deque(
            np.zeros((self.lanes, self.n_input)) for _ in range(self.actuators.latency_steps)
        )

    def advance(self, command: FloatArray) -> FloatArray:
        self.queue.append(np.array(command, dtype=np.float64))
        due = self.queue.popleft()
        self.velocity = self.velocity + self.actuators.lag_gain(self.dt_s) * (due - self.velocity)
        return self.velocity.copy()

    def before_effect(self) -> FloatArray:
        """The velocity in effect just before a command sent now takes effect."""
        ahead = self.ahead()
        return ahead[-1] if ahead else self.velocity

    def ahead(self) -> list[FloatArray]:
        """The velocities of the periods before a command sent now takes effect (one per
        period of latency), from the commands already queued: what the planner predicts."""
        gain, velocity = self.actuators.lag_gain(self.dt_s), self.velocity
        out: list[FloatArray] = []
        for due in self.queue:
            velocity = velocity + gain * (due - velocity)
            out.append(velocity)
        return out
