"""The fake Fetch behaves like the robot over ROS 1: base limits and watchdog, arm trajectories.

Each test gets its own Debian rosmaster and fake Fetch (fixture ``fake_fetch``), drives them
from a separate Debian-python3 process (``fetch_probe.py``) and checks what came back against
the Fetch's published numbers (fetch_ros, robot_controllers) and against integrals of the reported
velocities.
"""

from __future__ import annotations

import itertools
import json
import math
from typing import Any, Protocol

import pytest

# From fetch_ros and robot_controllers, kept apart from the fake's own constants on purpose.
MAX_LINEAR_MPS = 1.0
MAX_ANGULAR_RADPS = 4.5
MAX_LINEAR_MPS2 = 0.75
MAX_ANGULAR_RADPS2 = 3.0
CMD_TIMEOUT_S = 0.25
WHEEL_RADIUS_M = 0.0605
ARM_SPEED_LIMITS = {
    "shoulder_pan_joint": 1.256,
    "shoulder_lift_joint": 1.454,
    "upperarm_roll_joint": 1.571,
    "elbow_flex_joint": 1.521,
    "forearm_roll_joint": 1.571,
    "wrist_flex_joint": 2.268,
    "wrist_roll_joint": 2.268,
}
# The probe publishes /cmd_vel at 20 Hz, so the last command precedes its stop by <= 0.05 s.
CMD_PERIOD_S = 0.05
# Slack for scheduling delays between processes on a busy machine.
LATENCY_S = 0.15


class RosGraph(Protocol):
    """What these tests use of the ``fake_fetch`` fixture."""

    def probe(self, *args: str, timeout_s: float = ...) -> dict[str, Any]: ...


class RosToolchain(Protocol):
    """What these tests use of the ``ros_toolchain`` fixture."""

    problems: list[str]
    install_hint: str


def _t(samples: list[list[float]]) -> list[float]:
    return [s[0] for s in samples]


def _integral(ts: list[float], values: list[float]) -> float:
    """Trapezoidal integral of ``values`` over ``ts``."""
    return sum(
        0.5 * (v0 + v1) * (t1 - t0)
        for (t0, t1), (v0, v1) in zip(
            itertools.pairwise(ts), itertools.pairwise(values), strict=True
        )
    )


def _yaw(sample: list[float]) -> float:
    """Yaw of an odom sample ``[t, x, y, qz, qw, v, w]`` (rotation about z only)."""
    return 2.0 * math.atan2(sample[3], sample[4])


def _unwrapped(angles: list[float]) -> list[float]:
    out = [angles[0]]
    for a in angles[1:]:
        out.append(out[-1] + math.remainder(a - out[-1], 2.0 * math.pi))
    return out


def _drive(graph: RosGraph, linear: float, angular: float, drive_s: float, silence_s: float) -> Any:
    return graph.probe(
        "base",
        f"--linear={linear}",
        f"--angular={angular}",
        f"--drive-s={drive_s}",
        f"--silence-s={silence_s}",
    )


def _arm(graph: RosGraph, goals: list[dict[str, Any]]) -> Any:
    return graph.probe("arm", "--goals", json.dumps(goals))


def test_ros_toolchain_is_installed(ros_toolchain: RosToolchain) -> None:
    problems = "; ".join(ros_toolchain.problems)
    assert not problems, f"{problems}. Install with: {ros_toolchain.install_hint}"


def test_base_drives_and_brakes_when_commands_stop(fake_fetch: RosGraph) -> None:
    speed = 0.5
    report = _drive(fake_fetch, speed, 0.0, drive_s=1.5, silence_s=1.5)
    odom, t_stop = report["odom"], report["t_stop"]
    ts, vs = _t(odom), [s[5] for s in odom]

    # The pose is the integral of the reported twist, and the base went straight.
    x_end, y_end = odom[-1][1] - odom[0][1], odom[-1][2] - odom[0][2]
    assert x_end == pytest.approx(_integral(ts, vs), abs=0.01)
    assert abs(y_end) < 1e-9
    assert abs(_yaw(odom[-1])) < 1e-9
    # Ramp up, cruise at the commanded speed, then keep going until the watchdog fires.
    assert max(vs) == pytest.approx(speed, abs=1e-9)
    assert (
        max(v for t, v in zip(ts, vs, strict=True) if t < speed / MAX_LINEAR_MPS2 - LATENCY_S)
        < speed
    )
    assert min(v for t, v in zip(ts, vs, strict=True) if 1.0 < t < t_stop + 0.1) > 0.95 * speed
    # Watchdog: braking at 0.75 m/s^2 starts at most 0.25 s after the last command.
    stopped_by = t_stop + CMD_TIMEOUT_S + speed / MAX_LINEAR_MPS2 + LATENCY_S
    after = [v for t, v in zip(ts, vs, strict=True) if t > stopped_by]
    assert after, "the probe stopped recording too early"
    assert all(v == 0.0 for v in after), "base still moving after the command timeout"
    # Distance from first principles: the ramp-up loss equals the braking gain, so the base
    # covers speed * (time until the watchdog fires).
    expected_x = speed * (t_stop + CMD_TIMEOUT_S)
    assert x_end == pytest.approx(expected_x, abs=speed * (CMD_PERIOD_S + LATENCY_S))
    # Wheel angles agree with the odometry: rolling without slip.
    wheels = report["wheels"]
    left, right = (wheels[-1][k] - wheels[0][k] for k in (1, 2))
    assert left == pytest.approx(right, abs=1e-9)
    assert WHEEL_RADIUS_M * 0.5 * (left + right) == pytest.approx(x_end, rel=0.02)


def test_base_speed_and_acceleration_are_limited(fake_fetch: RosGraph) -> None:
    # Silence long enough for the base to brake to a stop before the turn.
    forward = _drive(fake_fetch, 3.0, 0.0, drive_s=2.0, silence_s=2.0)["odom"]
    vs = [s[5] for s in forward]
    assert max(vs) == pytest.approx(MAX_LINEAR_MPS, abs=1e-9)
    t_moving = next(s[0] for s in forward if s[5] > 0.0)
    t_full = next(s[0] for s in forward if s[5] >= MAX_LINEAR_MPS - 1e-9)
    assert MAX_LINEAR_MPS / (t_full - t_moving) == pytest.approx(MAX_LINEAR_MPS2, rel=0.1)

    turning = _drive(fake_fetch, 0.0, -10.0, drive_s=2.0, silence_s=0.0)["odom"]
    ws = [s[6] for s in turning]
    assert min(ws) == pytest.approx(-MAX_ANGULAR_RADPS, abs=1e-9)
    assert all(abs(s[5]) == 0.0 for s in turning), "pure rotation must not translate"
    yaw_change = _unwrapped([_yaw(s) for s in turning])
    assert yaw_change[-1] - yaw_change[0] == pytest.approx(_integral(_t(turning), ws), abs=0.02)


def _arm_trace(report: dict[str, Any], joint: str) -> tuple[list[float], list[float]]:
    column = 1 + report["joint_names"].index(joint)
    samples = report["joints"]
    return [s[0] for s in samples], [s[column] for s in samples]


def _max_speed(ts: list[float], qs: list[float]) -> float:
    return max(
        abs(q1 - q0) / (t1 - t0)
        for (t0, t1), (q0, q1) in zip(itertools.pairwise(ts), itertools.pairwise(qs), strict=True)
        if t1 > t0
    )


def test_arm_follows_a_trajectory_goal(fake_fetch: RosGraph) -> None:
    target = {
        "shoulder_pan_joint": 0.6,
        "shoulder_lift_joint": -0.4,
        "upperarm_roll_joint": 0.3,
        "elbow_flex_joint": 1.0,
        "forearm_roll_joint": -0.5,
        "wrist_flex_joint": 0.8,
        "wrist_roll_joint": 0.2,
    }
    duration_s = 1.0
    report = _arm(fake_fetch, [{"at_s": 0.0, "duration_s": duration_s, "positions": target}])

    (goal,) = report["goals"]
    assert goal["status"] == "SUCCEEDED"
    assert goal["error_code"] == 0
    for joint, q_goal in target.items():
        ts, qs = _arm_trace(report, joint)
        assert qs[0] == pytest.approx(0.0, abs=1e-9)
        assert qs[-1] == pytest.approx(q_goal, abs=1e-3), joint
        # Linear in time from 0 to the goal: halfway at half the duration.
        q_mid = next(q for t, q in zip(ts, qs, strict=True) if t >= 0.5 * duration_s)
        assert q_mid == pytest.approx(0.5 * q_goal, abs=0.1 * abs(q_goal) + 0.02), joint
        assert _max_speed(ts, qs) <= 1.05 * ARM_SPEED_LIMITS[joint], joint
    _, torso = _arm_trace(report, "torso_lift_joint")
    assert max(torso) == min(torso), "the torso must not move"


def test_new_goal_is_spliced_into_the_running_one(fake_fetch: RosGraph) -> None:
    first = {"at_s": 0.0, "duration_s": 2.0, "positions": {"shoulder_pan_joint": 1.2}}
    second = {"at_s": 0.5, "duration_s": 1.0, "positions": {"shoulder_pan_joint": -0.4}}
    report = _arm(fake_fetch, [first, second])

    assert [g["status"] for g in report["goals"]] == ["PREEMPTED", "SUCCEEDED"]
    ts, pan = _arm_trace(report, "shoulder_pan_joint")
    assert pan[-1] == pytest.approx(-0.4, abs=1e-3)
    # The first goal ran (0.6 rad/s) until the second took over from where the arm was.
    assert 0.15 < max(pan) < 0.6 * (0.5 + LATENCY_S)
    assert _max_speed(ts, pan) <= 1.05 * ARM_SPEED_LIMITS["shoulder_pan_joint"]


def test_goal_for_the_wrong_joints_is_rejected(fake_fetch: RosGraph) -> None:
    goal = {"duration_s": 1.0, "positions": {"torso_lift_joint": 0.1}, "complete": False}
    report = _arm(fake_fetch, [goal])

    (result,) = report["goals"]
    assert result["status"] == "ABORTED"
    assert result["error_code"] == -2  # INVALID_JOINTS
    assert "shoulder_pan_joint" in result["error_string"]


def test_goal_outside_joint_limits_is_rejected(fake_fetch: RosGraph) -> None:
    goal = {"duration_s": 1.0, "positions": {"shoulder_pan_joint": 2.0}}
    report = _arm(fake_fetch, [goal])

    (result,) = report["goals"]
    assert result["status"] == "ABORTED"
    assert result["error_code"] == -1  # INVALID_GOAL
    assert "shoulder_pan_joint" in result["error_string"]
    _, pan = _arm_trace(report, "shoulder_pan_joint")
    assert max(abs(q) for q in pan) == 0.0, "a rejected goal must not move the arm"
