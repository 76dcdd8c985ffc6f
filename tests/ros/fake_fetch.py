#!/usr/bin/python3
"""A stand-in for a Fetch robot's ROS 1 interfaces, so the bridge can be tested without one.

It offers what the bridge uses on a real Fetch (as fetch_ros and robot_controllers publish it):

- ``/cmd_vel`` (geometry_msgs/Twist) drives a differential-drive base with the Fetch base
  controller's limits (1.0 m/s, 4.5 rad/s, 0.75 m/s², 3.0 rad/s²; wheels at most 17.4 rad/s)
  and its 0.25 s command timeout, after which the base brakes to a stop;
- ``/odom`` (nav_msgs/Odometry) and ``/joint_states`` (sensor_msgs/JointState, all 15 Fetch
  joints) at 100 Hz;
- ``arm_controller/follow_joint_trajectory`` (control_msgs/FollowJointTrajectory): the arm
  follows the trajectory within its joint velocity limits, and a new goal is spliced into the
  running one (the running goal ends as preempted) as the robot does for streamed goals.

The torso (``~torso_lift_m``), head and gripper stay where they start; the arm starts at
``~arm_positions`` (zeros by default). Run it with Debian's interpreter and the
generated control_msgs on the path::

    PYTHONPATH=services/fetch_bridge/ros_gen /usr/bin/python3 tests/ros/fake_fetch.py
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from typing import NamedTuple

# Debian's ROS 1 packages ship no type information.
import actionlib  # type: ignore[import-not-found]
import rospy  # type: ignore[import-not-found]
from geometry_msgs.msg import Quaternion, Twist  # type: ignore[import-not-found]
from nav_msgs.msg import Odometry  # type: ignore[import-not-found]
from sensor_msgs.msg import JointState  # type: ignore[import-not-found]
from trajectory_msgs.msg import JointTrajectoryPoint  # type: ignore[import-not-found]

try:
    from control_msgs.msg import (  # type: ignore[import-not-found]
        FollowJointTrajectoryAction,
        FollowJointTrajectoryFeedback,
        FollowJointTrajectoryGoal,
        FollowJointTrajectoryResult,
    )
except ImportError as exc:  # the classes are generated at setup time, not committed
    raise SystemExit(
        f"fake_fetch: cannot import control_msgs ({exc}); run "
        "services/fetch_bridge/generate_msgs.py and put its ros_gen folder on PYTHONPATH"
    ) from exc

RATE_HZ = 100.0

JOINT_NAMES = (
    "l_wheel_joint",
    "r_wheel_joint",
    "torso_lift_joint",
    "bellows_joint",
    "head_pan_joint",
    "head_tilt_joint",
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
    "l_gripper_finger_joint",
    "r_gripper_finger_joint",
)
ARM_JOINTS = JOINT_NAMES[6:13]
TORSO_MAX_M = 0.38615

# Base geometry and base controller defaults of the Fetch.
TRACK_WIDTH_M = 0.37476
WHEEL_RADIUS_M = 0.0605
WHEEL_MAX_RADPS = 17.4
MAX_LINEAR_MPS = 1.0
MAX_ANGULAR_RADPS = 4.5
MAX_LINEAR_MPS2 = 0.75
MAX_ANGULAR_RADPS2 = 3.0
CMD_TIMEOUT_S = 0.25

# Defaults where a goal leaves a tolerance at 0 ("use the controller's default").
DEFAULT_GOAL_TOLERANCE_RAD = 0.01
DEFAULT_GOAL_TIME_TOLERANCE_S = 1.0


class JointLimit(NamedTuple):
    """Position range (rad) and speed limit (rad/s) of one arm joint, from the Fetch URDF."""

    lower: float
    upper: float
    velocity: float


ARM_LIMITS = {
    "shoulder_pan_joint": JointLimit(-1.6056, 1.6056, 1.256),
    "shoulder_lift_joint": JointLimit(-1.221, 1.518, 1.454),
    "upperarm_roll_joint": JointLimit(-math.inf, math.inf, 1.571),
    "elbow_flex_joint": JointLimit(-2.251, 2.251, 1.521),
    "forearm_roll_joint": JointLimit(-math.inf, math.inf, 1.571),
    "wrist_flex_joint": JointLimit(-2.16, 2.16, 2.268),
    "wrist_roll_joint": JointLimit(-math.inf, math.inf, 2.268),
}


def _clamp(value: float, lower: float, upper: float) -> float:
    return min(max(value, lower), upper)


def _ramp(current: float, target: float, max_step: float) -> float:
    """Move ``current`` toward ``target`` by at most ``max_step``."""
    return current + _clamp(target - current, -max_step, max_step)


def _wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


class DiffDriveBase:
    """The Fetch base: velocity commands with limits and a watchdog, integrated into odometry.

    Attributes:
        x_m, y_m, yaw_rad: pose in the odom frame.
        linear_mps, angular_radps: velocity being driven, in base_link.
        wheel_rad: left and right wheel angles.
        wheel_radps: left and right wheel speeds.
    """

    def __init__(self) -> None:
        self.x_m = self.y_m = self.yaw_rad = 0.0
        self.linear_mps = self.angular_radps = 0.0
        self.wheel_rad = [0.0, 0.0]
        self.wheel_radps = [0.0, 0.0]
        self._cmd = (0.0, 0.0)
        self._cmd_s = -math.inf

    def command(self, linear_mps: float, angular_radps: float, now_s: float) -> None:
        """Take a /cmd_vel command, clamped to the base controller's speed limits.

        Args:
            linear_mps: forward speed asked for.
            angular_radps: yaw rate asked for.
            now_s: arrival time on the clock that :meth:`step` gets.
        """
        if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
            # A NaN would poison the integrated pose for good; the command is dropped and
            # the watchdog stops the base if no good one follows.
            rospy.logwarn_throttle(1.0, "fake_fetch: non-finite /cmd_vel dropped")
            return
        self._cmd = (
            _clamp(linear_mps, -MAX_LINEAR_MPS, MAX_LINEAR_MPS),
            _clamp(angular_radps, -MAX_ANGULAR_RADPS, MAX_ANGULAR_RADPS),
        )
        self._cmd_s = now_s

    def step(self, dt_s: float, now_s: float) -> None:
        """Advance the base by ``dt_s`` seconds.

        Args:
            dt_s: time since the previous step.
            now_s: current time on the clock :meth:`command` was given.
        """
        stale = now_s - self._cmd_s > CMD_TIMEOUT_S
        target_linear, target_angular = (0.0, 0.0) if stale else self._cmd
        # Like the robot's base controller, speed changes (braking included) are
        # acceleration limited, so a timeout brakes rather than stops dead.
        linear = _ramp(self.linear_mps, target_linear, MAX_LINEAR_MPS2 * dt_s)
        angular = _ramp(self.angular_radps, target_angular, MAX_ANGULAR_RADPS2 * dt_s)
        half_track = 0.5 * TRACK_WIDTH_M
        left = (linear - angular * half_track) / WHEEL_RADIUS_M
        right = (linear + angular * half_track) / WHEEL_RADIUS_M
        # Full speed and full turn at once exceed what the wheel motors can do; scaling both
        # keeps the commanded path curvature.
        excess = max(abs(left), abs(right)) / WHEEL_MAX_RADPS
        if excess > 1.0:
            linear, angular, left, right = (q / excess for q in (linear, angular, left, right))
        # Speeds change linearly within a step, so their step averages integrate exactly;
        # the midpoint heading keeps arcs accurate to second order in dt.
        mean_linear = 0.5 * (self.linear_mps + linear)
        mean_angular = 0.5 * (self.angular_radps + angular)
        heading = self.yaw_rad + 0.5 * mean_angular * dt_s
        self.x_m += mean_linear * math.cos(heading) * dt_s
        self.y_m += mean_linear * math.sin(heading) * dt_s
        self.yaw_rad = _wrap_angle(self.yaw_rad + mean_angular * dt_s)
        self.wheel_rad = [
            q + 0.5 * (before + after) * dt_s
            for q, before, after in zip(
                self.wheel_rad, self.wheel_radps, (left, right), strict=True
            )
        ]
        self.linear_mps, self.angular_radps = linear, angular
        self.wheel_radps = [left, right]


class Knot(NamedTuple):
    """One trajectory point: absolute time (s) and arm joint positions in ARM_JOINTS order."""

    t_s: float
    positions: tuple[float, ...]


class ArmFollower:
    """The arm controller: tracks a piecewise-linear trajectory within the joint limits.

    Between knots the desired positions are interpolated linearly (the robot uses splines;
    linear is enough to exercise the interface), and the joints chase them no faster than
    their velocity limits.

    Attributes:
        positions: joint positions (rad), ARM_JOINTS order.
        velocities: joint speeds of the last step (rad/s).
    """

    def __init__(self, positions: tuple[float, ...], now_s: float) -> None:
        self.positions = list(positions)
        self.velocities = [0.0] * len(ARM_JOINTS)
        self._knots = [Knot(now_s, tuple(positions))]

    @property
    def end_s(self) -> float:
        """Time of the last knot."""
        return self._knots[-1].t_s

    @property
    def final(self) -> tuple[float, ...]:
        """Positions of the last knot."""
        return self._knots[-1].positions

    def desired(self, t_s: float) -> tuple[float, ...]:
        """Trajectory positions at time ``t_s``; held constant outside the knots."""
        knots = self._knots
        if t_s <= knots[0].t_s:
            return knots[0].positions
        for before, after in itertools.pairwise(knots):
            if before.t_s <= t_s < after.t_s:
                s = (t_s - before.t_s) / (after.t_s - before.t_s)
                return tuple(
                    a + s * (b - a) for a, b in zip(before.positions, after.positions, strict=True)
                )
        return knots[-1].positions

    def splice(self, start_s: float, points: list[Knot], now_s: float) -> None:
        """Splice a new trajectory into the running one.

        The running trajectory stays in force until the new one starts; from there the new
        points take over, joined to the running trajectory's position at the splice time so
        that the desired motion has no jump.

        Args:
            start_s: the new trajectory's start (its header stamp, or now when unstamped).
            points: new points with ``t_s`` relative to ``start_s``.
            now_s: current time.
        """
        splice_s = max(start_s, now_s)
        joined = Knot(splice_s, self.desired(splice_s))
        future = [Knot(start_s + p.t_s, p.positions) for p in points if start_s + p.t_s > splice_s]
        if not future:
            # Every point is already due: head for the last one at the joints' top speed.
            future = [Knot(splice_s, points[-1].positions)]
        self._knots = [k for k in self._knots if k.t_s < splice_s] + [joined] + future

    def hold(self, now_s: float) -> None:
        """Stop where the arm is now (what the controller does when a goal is canceled)."""
        self._knots = [Knot(now_s, tuple(self.positions))]

    def step(self, dt_s: float, now_s: float) -> None:
        """Move the joints toward the desired positions for ``dt_s`` seconds."""
        target = self.desired(now_s)
        for i, name in enumerate(ARM_JOINTS):
            limit = ARM_LIMITS[name]
            speed = _clamp((target[i] - self.positions[i]) / dt_s, -limit.velocity, limit.velocity)
            self.positions[i] = _clamp(self.positions[i] + speed * dt_s, limit.lower, limit.upper)
            self.velocities[i] = speed
        # Knots wholly in the past no longer matter; keep the one the current segment starts at.
        while len(self._knots) > 1 and self._knots[1].t_s <= now_s:
            self._knots.pop(0)


class GoalRejectedError(Exception):
    """A FollowJointTrajectory goal the controller cannot run.

    Attributes:
        error_code: a FollowJointTrajectoryResult error code.
        text: what was wrong, for the result's error_string.
    """

    def __init__(self, error_code: int, text: str) -> None:
        super().__init__(text)
        self.error_code = error_code
        self.text = text


def parse_goal(goal: FollowJointTrajectoryGoal) -> list[Knot]:
    """Check a goal the way the arm controller must, and return its points in ARM_JOINTS order.

    Raises:
        GoalRejectedError: joints other than the 7 arm joints, no points, a point of the wrong
            size, non-finite numbers, times going backwards, or a position outside the joint
            limits (the fake is stricter than the robot here: a bridge must never ask for it).
    """
    names = list(goal.trajectory.joint_names)
    if sorted(names) != sorted(ARM_JOINTS):
        raise GoalRejectedError(
            FollowJointTrajectoryResult.INVALID_JOINTS,
            f"goal joints {names} are not the arm_controller joints {list(ARM_JOINTS)}",
        )
    if not goal.trajectory.points:
        raise GoalRejectedError(
            FollowJointTrajectoryResult.INVALID_GOAL, "trajectory has no points"
        )
    order = [names.index(joint) for joint in ARM_JOINTS]
    knots: list[Knot] = []
    for k, point in enumerate(goal.trajectory.points):
        t_s = point.time_from_start.to_sec()
        if len(point.positions) != len(names):
            raise GoalRejectedError(
                FollowJointTrajectoryResult.INVALID_GOAL,
                f"point {k} has {len(point.positions)} positions for {len(names)} joints",
            )
        positions = tuple(float(point.positions[i]) for i in order)
        if not all(math.isfinite(q) for q in (t_s, *positions)):
            raise GoalRejectedError(
                FollowJointTrajectoryResult.INVALID_GOAL, f"point {k} is not finite"
            )
        if knots and t_s < knots[-1].t_s:
            raise GoalRejectedError(
                FollowJointTrajectoryResult.INVALID_GOAL, f"point {k} goes back in time"
            )
        for joint, q in zip(ARM_JOINTS, positions, strict=True):
            limit = ARM_LIMITS[joint]
            if not limit.lower <= q <= limit.upper:
                raise GoalRejectedError(
                    FollowJointTrajectoryResult.INVALID_GOAL,
                    f"point {k}: {joint} = {q} outside [{limit.lower}, {limit.upper}]",
                )
        knots.append(Knot(t_s, positions))
    return knots


class FakeFetch:
    """The ROS node: wires the base and arm models to topics and the action server."""

    def __init__(self) -> None:
        now_s = rospy.get_time()
        self._torso_m = _clamp(float(rospy.get_param("~torso_lift_m", 0.0)), 0.0, TORSO_MAX_M)
        arm_start = tuple(float(q) for q in rospy.get_param("~arm_positions", [0.0] * 7))
        if len(arm_start) != len(ARM_JOINTS):
            raise SystemExit(f"fake_fetch: ~arm_positions needs {len(ARM_JOINTS)} values")
        self._base = DiffDriveBase()
        self._arm = ArmFollower(arm_start, now_s)
        # /cmd_vel arrives on a rospy thread while the control loop reads the base.
        self._base_lock = threading.Lock()
        self._goal_tolerance = [DEFAULT_GOAL_TOLERANCE_RAD] * len(ARM_JOINTS)
        self._goal_deadline_s = math.inf
        self._goal_start_s = now_s

        self._odom_pub = rospy.Publisher("odom", Odometry, queue_size=10)
        self._joint_pub = rospy.Publisher("joint_states", JointState, queue_size=10)
        rospy.Subscriber("cmd_vel", Twist, self._on_cmd_vel, queue_size=10)
        # Goal-callback style, polled from the control loop: every actionlib call then comes
        # from one thread, so no lock of ours is ever held across actionlib's own locks.
        self._server = actionlib.SimpleActionServer(
            "arm_controller/follow_joint_trajectory", FollowJointTrajectoryAction, auto_start=False
        )
        self._server.start()

    def _on_cmd_vel(self, msg: Twist) -> None:
        with self._base_lock:
            self._base.command(msg.linear.x, msg.angular.z, time.monotonic())

    def _accept_goal(self, now_s: float) -> None:
        goal = self._server.accept_new_goal()
        try:
            points = parse_goal(goal)
        except GoalRejectedError as rejected:
            rospy.logwarn("fake_fetch: goal rejected: %s", rejected.text)
            result = FollowJointTrajectoryResult(
                error_code=rejected.error_code, error_string=rejected.text
            )
            self._server.set_aborted(result, rejected.text)
            return
        stamp_s = goal.trajectory.header.stamp.to_sec()
        self._goal_start_s = stamp_s if stamp_s > 0.0 else now_s
        self._arm.splice(self._goal_start_s, points, now_s)
        asked = {t.name: t.position for t in goal.goal_tolerance if t.position > 0.0}
        self._goal_tolerance = [asked.get(j, DEFAULT_GOAL_TOLERANCE_RAD) for j in ARM_JOINTS]
        slack_s = goal.goal_time_tolerance.to_sec() or DEFAULT_GOAL_TIME_TOLERANCE_S
        self._goal_deadline_s = self._arm.end_s + slack_s

    def _serve_action(self, now_s: float) -> None:
        if self._server.is_new_goal_available():
            self._accept_goal(now_s)
            return
        if not self._server.is_active():
            return
        if self._server.is_preempt_requested():
            # A cancel. (A newer goal is accepted above instead; if one lands between the two
            # checks, the arm holds for one step and the next step splices it in.)
            self._arm.hold(now_s)
            self._server.set_preempted()
            return
        final = self._arm.final
        errors = [q - f for q, f in zip(self._arm.positions, final, strict=True)]
        self._server.publish_feedback(self._feedback(now_s))
        if now_s >= self._arm.end_s and all(
            abs(e) <= tol for e, tol in zip(errors, self._goal_tolerance, strict=True)
        ):
            self._server.set_succeeded(
                FollowJointTrajectoryResult(error_code=FollowJointTrajectoryResult.SUCCESSFUL)
            )
        elif now_s > self._goal_deadline_s:
            worst = max(range(len(errors)), key=lambda i: abs(errors[i]) - self._goal_tolerance[i])
            text = f"{ARM_JOINTS[worst]} is {errors[worst]:+.4f} rad off its goal"
            code = FollowJointTrajectoryResult.GOAL_TOLERANCE_VIOLATED
            result = FollowJointTrajectoryResult(error_code=code, error_string=text)
            self._server.set_aborted(result, text)

    def _feedback(self, now_s: float) -> FollowJointTrajectoryFeedback:
        desired = self._arm.desired(now_s)
        since_start = rospy.Duration.from_sec(max(0.0, now_s - self._goal_start_s))
        feedback = FollowJointTrajectoryFeedback()
        feedback.header.stamp = rospy.Time.from_sec(now_s)
        feedback.joint_names = list(ARM_JOINTS)
        feedback.desired = JointTrajectoryPoint(positions=desired, time_from_start=since_start)
        feedback.actual = JointTrajectoryPoint(
            positions=list(self._arm.positions),
            velocities=list(self._arm.velocities),
            time_from_start=since_start,
        )
        feedback.error = JointTrajectoryPoint(
            positions=[d - q for d, q in zip(desired, self._arm.positions, strict=True)],
            time_from_start=since_start,
        )
        return feedback

    def _publish(self, stamp: rospy.Time) -> None:
        base = self._base
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id = "odom"
        odom.child_frame_id = "base_link"
        odom.pose.pose.position.x = base.x_m
        odom.pose.pose.position.y = base.y_m
        odom.pose.pose.orientation = Quaternion(
            0.0, 0.0, math.sin(0.5 * base.yaw_rad), math.cos(0.5 * base.yaw_rad)
        )
        odom.twist.twist.linear.x = base.linear_mps
        odom.twist.twist.angular.z = base.angular_radps
        self._odom_pub.publish(odom)

        joints = JointState()
        joints.header.stamp = stamp
        joints.name = list(JOINT_NAMES)
        # Order of JOINT_NAMES: wheels, torso, bellows, head pan/tilt, arm, gripper fingers;
        # all but the wheels and the arm stand still.
        held = [self._torso_m, 0.0, 0.0, 0.0]
        joints.position = [*base.wheel_rad, *held, *self._arm.positions, 0.0, 0.0]
        joints.velocity = [*base.wheel_radps, 0.0, 0.0, 0.0, 0.0, *self._arm.velocities, 0.0, 0.0]
        joints.effort = [0.0] * len(JOINT_NAMES)
        self._joint_pub.publish(joints)

    def spin(self) -> None:
        """Run the 100 Hz control loop until the node shuts down."""
        rate = rospy.Rate(RATE_HZ)
        last_s = time.monotonic()
        rospy.loginfo("fake_fetch: ready")
        while not rospy.is_shutdown():
            mono_s = time.monotonic()
            # dt from the monotonic clock: a wall-clock step must not teleport the base.
            dt_s = max(mono_s - last_s, 1e-6)
            last_s = mono_s
            stamp = rospy.Time.now()
            # Trajectory times are ROS time, as goal header stamps are.
            now_s = stamp.to_sec()
            with self._base_lock:
                self._base.step(dt_s, mono_s)
                self._arm.step(dt_s, now_s)
                self._publish(stamp)
            self._serve_action(now_s)
            try:
                rate.sleep()
            except rospy.ROSInterruptException:
                break


def main() -> None:
    """Start the node and run until shut down."""
    rospy.init_node("fake_fetch")
    FakeFetch().spin()


if __name__ == "__main__":
    main()
