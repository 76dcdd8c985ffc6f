"""Robot-side safety of the bridge: command limits, the command watchdog, the latching e-stop.

Everything here holds whatever the planner does: a command is checked and clipped before it
can reach ROS, the robot is stopped when commands stop, and an e-stop stays engaged until it
is explicitly released. No ROS and no Zenoh in this module, so the rules are tested alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError, ParameterError
from cotransport.numerics.actuators import IDEAL, Actuators
from cotransport.numerics.kinematics import ARM_JOINTS, N_INPUT, N_THETA, Limits

#: Names of the entries of u, for logs: v (m/s), η (rad/s), then the arm joint rates.
U_NAMES = ("v", "eta", *ARM_JOINTS)

#: Entries of u within this of their limited value count as unchanged (float noise).
CLIP_TOLERANCE = 1e-12


class CommandRefusedError(CotransportError):
    """A command that must not reach the robot (wrong shape, non-finite, e-stop engaged).

    Attributes:
        reason: why, in words.
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"command refused: {reason}")


class GuardedCommand(NamedTuple):
    """A command as it may be sent, and what clipping changed."""

    u: FloatArray  # (9,) within the (scaled) limits
    arm_target: FloatArray  # (7,) arm positions at the end of the period, within limits
    changes: list[str]  # "name asked -> sent" for every clipped entry; empty if none


class CommandGuard:
    """Checks and clips commands to the Fetch's limits before they reach the robot.

    Args:
        limits: the Fetch's position and speed limits (``FetchKinematics().limits``).
        dt_s: the control period τ over which a command is executed.
        speed_scale: factor in (0, 1] on every speed limit (a first test on a real robot
            runs slow).
        arm_only: never move the base (v = η = 0), whatever the planner asks for.

    Raises:
        ParameterError: a speed scale outside (0, 1] or a non-positive period.
    """

    def __init__(
        self, limits: Limits, dt_s: float, speed_scale: float = 1.0, arm_only: bool = False
    ) -> None:
        if not (math.isfinite(speed_scale) and 0.0 < speed_scale <= 1.0):
            raise ParameterError("speed_scale", "a factor in (0, 1]", speed_scale)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ParameterError("dt_s", "a positive period", dt_s)
        self.limits = Limits(
            theta_lower=limits.theta_lower,
            theta_upper=limits.theta_upper,
            u_max=limits.u_max * speed_scale,
        )
        self.dt_s = dt_s
        self.speed_scale = speed_scale
        self.arm_only = arm_only

    def check(
        self,
        u: FloatArray,
        theta: FloatArray,
        previous: FloatArray | None = None,
        actuators: Actuators = IDEAL,
    ) -> GuardedCommand:
        """Refuse what cannot be sent, clip the rest.

        Args:
            u: (9,) the command as received.
            theta: (8,) the robot's measured θ, from which the command is executed.
            previous: (9,) the command sent before it (zeros: at rest).
            actuators: The run's actuators: a command outside their wheel speeds, caps or
                accelerations is projected as the sim does (``Actuators.limit``).

        Raises:
            CommandRefusedError: u is not 9 numbers, or u or θ holds NaN or infinity (the
                JSON decoder already refuses those; this is checked again so that nothing
                non-finite can ever reach ROS).
        """
        u = np.asarray(u, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        if u.shape != (N_INPUT,):
            raise CommandRefusedError(f"u has shape {u.shape}, expected ({N_INPUT},)")
        if theta.shape != (N_THETA,):
            raise CommandRefusedError(f"theta has shape {theta.shape}, expected ({N_THETA},)")
        if not np.all(np.isfinite(u)):
            bad = [U_NAMES[i] for i in np.flatnonzero(~np.isfinite(u))]
            raise CommandRefusedError(f"non-finite {', '.join(bad)}")
        if not np.all(np.isfinite(theta)):
            raise CommandRefusedError("the measured robot state is not finite")
        if actuators.ideal:
            sent = self.limits.clip_command(u, theta, self.dt_s)
        else:
            before = (
                np.zeros(N_INPUT) if previous is None else np.asarray(previous, dtype=np.float64)
            )
            sent = actuators.limit(u[None], before[None], theta[None], self.limits, self.dt_s)[0]
        changed = np.abs(sent - u) > CLIP_TOLERANCE * np.maximum(1.0, np.abs(u))
        if self.arm_only:  # the operator's choice, so not reported as clipping
            sent[:2] = 0.0
            changed[:2] = False
        changes = [f"{U_NAMES[i]} {u[i]:+.4g} -> {sent[i]:+.4g}" for i in np.flatnonzero(changed)]
        # clip_command keeps θ + τ·ω inside the limits; clip_theta again so that float
        # rounding (or a joint measured just past its limit) never yields a goal outside.
        target = self.limits.clip_theta(theta + self.dt_s * sent[1:])[1:]
        return GuardedCommand(sent, target, changes)


@dataclass
class Watchdog:
    """Expires when no valid command was fed for ``timeout_s`` while the robot moves.

    Not a thread: the bridge polls :meth:`expired` under the same lock that sends commands,
    so a command that arrives just as the watchdog fires can never be stopped by it.

    Attributes:
        timeout_s: the allowed silence (the Fetch base controller's own is 0.25 s).
    """

    timeout_s: float
    _last_s: float = -math.inf
    _armed: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0.0):
            raise ParameterError("watchdog_s", "a positive time (s)", self.timeout_s)

    def feed(self, now_s: float) -> None:
        """A valid command went to the robot at ``now_s``."""
        self._last_s = now_s
        self._armed = True

    def disarm(self) -> None:
        """The robot was stopped; nothing to watch until the next command."""
        self._armed = False

    @property
    def armed(self) -> bool:
        return self._armed

    def silence_s(self, now_s: float) -> float:
        """Time since the last command."""
        return now_s - self._last_s

    def expired(self, now_s: float) -> bool:
        """Armed and silent for longer than the timeout."""
        return self._armed and now_s - self._last_s > self.timeout_s


#: E-stop stamps are read within this much of the receiver's clock (ns): operator consoles
#: and the robot are expected to agree to well within it (NTP).
ESTOP_WINDOW_NS = 30_000_000_000
#: A release may be stamped at most this far ahead of the receiver's clock (ns): a console a
#: few seconds fast is served, a stamp further ahead is refused (and sets no mark).
ESTOP_AHEAD_NS = 5_000_000_000


@dataclass
class EStopLatch:
    """The e-stop: once engaged, it stays engaged until a release stamped after the
    engagement reached this machine, from the authority that engaged it.

    An engagement always engages (stopping is never refused) and is dated by this
    machine's clock when it arrives (``now_ns``), whatever its stamp says: a stamp far
    ahead would make it impossible to release, one far behind easy to release with an old
    message. A release must be stamped at most ``window_ns`` behind this clock and
    ``ahead_ns`` ahead of it (one stamped far ahead would clear every engagement to come),
    no earlier than the newest engagement, and later than every release taken before from
    the same authority: a release recorded off the bus and sent again is refused. An
    anonymous release's mark is its stamp capped at this clock: anyone may send one, so one
    stamped ahead must not refuse the honest ones that follow it (and a replay of it is no
    more than anyone can send).

    Authorities are operators whose signature was verified (``wire.operators``); "" is
    anyone. Each verified engagement holds the latch until its authority releases it; an
    anonymous one is released by any release the latch takes. With ``signed_only`` (the
    robot side knows operator keys) an anonymous release is never taken.

    Attributes:
        engaged: whether commands are refused.
        stamp_ns: when the newest engagement arrived: a release must be stamped later.
        reason: what the engaging message said.
        holders: the authorities whose engagements are not yet released.
        released_ns: per authority, the stamp of the last release taken (anonymous: capped
            at this clock).
    """

    engaged: bool = False
    stamp_ns: int = 0
    reason: str = ""
    window_ns: int = ESTOP_WINDOW_NS
    ahead_ns: int = ESTOP_AHEAD_NS
    signed_only: bool = False
    holders: set[str] = field(default_factory=set)
    released_ns: dict[str, int] = field(default_factory=dict)

    def engage(self, stamp_ns: int, reason: str, now_ns: int, authority: str = "") -> None:
        """Engage (again), dated ``now_ns`` (``stamp_ns`` is the sender's, not trusted)."""
        self.engaged = True
        self.stamp_ns = max(self.stamp_ns, now_ns)
        self.reason = reason
        if authority:
            self.holders.add(authority)

    def refusal(self, stamp_ns: int, now_ns: int, authority: str = "") -> str:
        """Why a release would be ignored, in words; "" if it would be taken."""
        if now_ns - stamp_ns > self.window_ns:
            return f"stamped more than {self.window_ns / 1e9:g} s before this clock"
        if stamp_ns - now_ns > self.ahead_ns:
            return f"stamped more than {self.ahead_ns / 1e9:g} s ahead of this clock"
        if stamp_ns < self.stamp_ns:
            return f"stamped before the engagement arrived ({self.stamp_ns})"
        if stamp_ns <= self.released_ns.get(authority, -1):
            return "not newer than the last release taken from it (a replay)"
        if self.signed_only and not authority:
            return "not signed by an operator"
        if self.holders and authority not in self.holders:
            return f"engaged by {', '.join(sorted(self.holders))}: only they release it"
        return ""

    def release(self, stamp_ns: int, now_ns: int, authority: str = "") -> bool:
        """Take a release unless :meth:`refusal` says why not; returns whether the latch is
        now released (it is not while another authority's engagement still holds)."""
        if self.refusal(stamp_ns, now_ns, authority):
            return False
        self.released_ns[authority] = stamp_ns if authority else min(stamp_ns, now_ns)
        self.holders.discard(authority)
        self.engaged = bool(self.holders)
        return not self.engaged
