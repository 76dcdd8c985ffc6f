"""The Fetch over ROS 1: /cmd_vel, the arm's FollowJointTrajectory action, /joint_states, /odom.

Import this module only after :func:`ros_env.prepare` has put Debian's rospy and the
generated control_msgs on the path (the bridge's entry point does).

Streaming the arm: the Fetch has no joint-velocity interface, so every control step sends
one short FollowJointTrajectory goal, a single point τ ahead (positions θ + τ·ω, velocities
ω). The controller splices each new goal into the running one, starting from where the arm
is. Goals carry a zero header stamp, which means "start on receipt": the bridge's clock and
the robot's need not be synchronized.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable

# Debian's ROS 1 packages and the generated control_msgs ship no type information.
import actionlib  # type: ignore[import-not-found]
import numpy as np
import rosgraph  # type: ignore[import-not-found]
import rospy  # type: ignore[import-not-found]
from control_msgs.msg import (  # type: ignore[import-not-found]
    FollowJointTrajectoryAction,
    FollowJointTrajectoryGoal,
)
from geometry_msgs.msg import PoseStamped, Twist  # type: ignore[import-not-found]
from nav_msgs.msg import Odometry  # type: ignore[import-not-found]
from sensor_msgs.msg import JointState  # type: ignore[import-not-found]
from trajectory_msgs.msg import JointTrajectoryPoint  # type: ignore[import-not-found]

from cotransport.checks import FloatArray
from cotransport.numerics.kinematics import ARM_JOINTS, TORSO_JOINT
from cotransport.runtime.tracking import HandleTracker

from .bridge import RobotDataError, RobotReading
from .ros_env import RosUnavailableError
from .safety import CommandRefusedError

log = logging.getLogger("cotransport.fetch_bridge.ros")

CMD_VEL = "/cmd_vel"
ODOM = "/odom"
JOINT_STATES = "/joint_states"
ARM_ACTION = "arm_controller/follow_joint_trajectory"
NODE_NAME = "cotransport_fetch_bridge"
MEASURED_JOINTS = (*ARM_JOINTS, TORSO_JOINT)


def yaw_of(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad) of a unit quaternion, Z-Y-X Euler convention."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _finite(values: Iterable[float], what: str) -> list[float]:
    """The values as floats, or CommandRefusedError: nothing non-finite goes to ROS."""
    out = [float(v) for v in values]
    if not all(math.isfinite(v) for v in out):
        raise CommandRefusedError(f"non-finite {what} {out}")
    return out


class RosFetch:
    """A Fetch (or the fake one) as the bridge's :class:`~.bridge.Robot`.

    Args:
        arm_action: the arm controller's FollowJointTrajectory action.
        node_name: the ROS node's name. Not anonymous on purpose: a second bridge for the
            same robot makes the master shut the first one down, so one bridge drives it.

    Raises:
        RosUnavailableError: no ROS master answers at ``ROS_MASTER_URI``.
    """

    def __init__(self, arm_action: str = ARM_ACTION, node_name: str = NODE_NAME) -> None:
        master_uri = rosgraph.get_master_uri()
        if not rosgraph.is_master_online(master_uri):
            raise RosUnavailableError(
                f"no ROS master at ROS_MASTER_URI={master_uri}; set ROS_MASTER_URI to the "
                "robot's master and ROS_IP to this machine's address on the robot's network"
            )
        # Signals stay the bridge's: it stops the robot before ROS goes down.
        rospy.init_node(node_name, anonymous=False, disable_signals=True)
        self.arm_action = arm_action
        self._lock = threading.Lock()
        self._joints: dict[str, tuple[float, float]] = {}  # name -> (position, received_s)
        self._odom: tuple[float, float, float, float] | None = None  # x, y, yaw, received_s
        self._cmd_vel = rospy.Publisher(CMD_VEL, Twist, queue_size=1, tcp_nodelay=True)
        self._subscribers = [
            rospy.Subscriber(
                JOINT_STATES, JointState, self._on_joints, queue_size=10, tcp_nodelay=True
            ),
            rospy.Subscriber(ODOM, Odometry, self._on_odom, queue_size=10, tcp_nodelay=True),
        ]
        self._arm = actionlib.SimpleActionClient(arm_action, FollowJointTrajectoryAction)

    # ------------------------------------------------------------------ measurements

    def _on_joints(self, msg: JointState) -> None:
        now = time.monotonic()
        if len(msg.position) != len(msg.name):
            return  # a message without positions (the gripper's effort-only ones, say)
        with self._lock:
            for name, position in zip(msg.name, msg.position, strict=True):
                self._joints[name] = (float(position), now)

    def _on_odom(self, msg: Odometry) -> None:
        q = msg.pose.pose.orientation
        pose = msg.pose.pose.position
        with self._lock:
            self._odom = (
                float(pose.x),
                float(pose.y),
                yaw_of(q.x, q.y, q.z, q.w),
                time.monotonic(),
            )

    def read(self) -> RobotReading:
        now = time.monotonic()
        with self._lock:
            odom = self._odom
            joints = [self._joints.get(name, (math.nan, -math.inf)) for name in MEASURED_JOINTS]
        if odom is None:
            odom = (math.nan, math.nan, math.nan, -math.inf)
        received = min(odom[3], *(t for _, t in joints))
        return RobotReading(
            odom_xy=np.array(odom[:2]),
            odom_yaw_rad=odom[2],
            arm_rad=np.array([q for q, _ in joints[: len(ARM_JOINTS)]]),
            torso_m=joints[-1][0],
            age_s=now - received,
        )

    def track_handle(self, topic: str, tracker: HandleTracker, robot: str) -> None:
        """Feed ``tracker`` the handle poses on ``topic`` (geometry_msgs/PoseStamped) for
        ``robot``'s tracked runs."""
        # A deep queue would hand over poses that are already stale; the latest one counts.
        self._subscribers.append(
            rospy.Subscriber(
                topic,
                PoseStamped,
                lambda msg: self._on_handle(msg, tracker, robot),
                queue_size=1,
                tcp_nodelay=True,
            )
        )

    def _on_handle(self, msg: PoseStamped, tracker: HandleTracker, robot: str) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        # The publishing node: the tracker binds to one (a second one is a conflict).
        source = str(getattr(msg, "_connection_header", {}).get("callerid", ""))
        stamp_s = msg.header.stamp.to_sec() or None  # 0: a tracker that does not stamp
        refused = tracker.offer(
            msg.header.frame_id, [p.x, p.y, p.z], [q.x, q.y, q.z, q.w], source, stamp_s
        )
        tracker.report(log, robot, refused)

    def missing(self) -> list[str]:
        """What the robot does not offer yet (empty when ready)."""
        problems = []
        with self._lock:
            have_odom = self._odom is not None
            absent = [name for name in MEASURED_JOINTS if name not in self._joints]
        if not have_odom:
            problems.append(f"no {ODOM}")
        if absent:
            problems.append(f"no {JOINT_STATES} for {', '.join(absent)}")
        if self._cmd_vel.get_num_connections() == 0:
            problems.append(f"nobody subscribes to {CMD_VEL} (base controller)")
        if not self._arm.wait_for_server(rospy.Duration.from_sec(0.01)):
            problems.append(f"no action server {self.arm_action} (arm controller)")
        return problems

    def wait_ready(self, timeout_s: float) -> None:
        """Wait for measurements, the base's subscription and the arm's action server.

        Raises:
            RobotDataError: something is still missing after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            problems = self.missing()
            if not problems:
                return
            if time.monotonic() > deadline or rospy.is_shutdown():
                raise RobotDataError(
                    f"the robot is not ready after {timeout_s} s: {'; '.join(problems)}"
                )
            time.sleep(0.05)

    def ok(self) -> bool:
        """False once ROS has shut this node down (another bridge took over, say)."""
        return not rospy.is_shutdown()

    # ------------------------------------------------------------------ commands

    def drive(self, v_mps: float, eta_radps: float) -> None:
        v, eta = _finite([v_mps, eta_radps], "base command")
        twist = Twist()
        twist.linear.x = v
        twist.angular.z = eta
        self._cmd_vel.publish(twist)

    def arm_goal(self, positions: FloatArray, velocities: FloatArray, duration_s: float) -> None:
        target = _finite(positions, "arm positions")
        rates = _finite(velocities, "arm velocities")
        (duration,) = _finite([duration_s], "goal duration")
        if len(target) != len(ARM_JOINTS) or len(rates) != len(ARM_JOINTS) or duration <= 0:
            raise CommandRefusedError(f"arm goal of {len(target)} joints over {duration} s")
        goal = FollowJointTrajectoryGoal()
        goal.trajectory.joint_names = list(ARM_JOINTS)
        # header.stamp stays 0: the controller starts the goal when it arrives.
        goal.trajectory.points = [
            JointTrajectoryPoint(
                positions=target,
                velocities=rates,
                time_from_start=rospy.Duration.from_sec(duration),
            )
        ]
        self._arm.send_goal(goal)

    def cancel_arm(self) -> None:
        self._arm.cancel_all_goals()

    def shutdown(self, reason: str) -> None:
        for subscriber in self._subscribers:
            subscriber.unregister()
        self._cmd_vel.unregister()
        rospy.signal_shutdown(reason)
