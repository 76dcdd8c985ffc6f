#!/usr/bin/python3
"""Drive a Fetch (the fake one in tests) over ROS 1 and print what came back as one JSON line.

The tests run under the project's virtual environment, which has no rospy; they run this
script with Debian's interpreter instead and judge the JSON it prints. Three commands:

``base``: publish /cmd_vel at 20 Hz for ``--drive-s`` seconds, then nothing for
``--silence-s``; report every /odom sample and the wheel angles from /joint_states.

``arm``: send FollowJointTrajectory goals (``--goals``, a JSON list of
``{"at_s", "duration_s", "positions": {joint: rad}, "complete"}``; with ``complete`` true,
the default, arm joints a goal leaves out keep their current position), wait for all of them
to end, and report each goal's final state and the arm's /joint_states trace.

``listen``: watch what another node (the bridge) sends the robot: every /cmd_vel Twist,
every goal and cancel on the arm's action, and the arm's /joint_states. Once both command
topics are connected it prints ``{"ready": true}``; after ``--duration-s`` it prints the
report. Its times are Unix seconds of arrival, comparable with the test's own clock.

All other times are seconds of ROS time since the first command went out.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from typing import Any

# Debian's ROS 1 packages ship no type information.
import actionlib  # type: ignore[import-not-found]
import rospy  # type: ignore[import-not-found]
from actionlib_msgs.msg import GoalID, GoalStatus  # type: ignore[import-not-found]
from control_msgs.msg import (  # type: ignore[import-not-found]
    FollowJointTrajectoryAction,
    FollowJointTrajectoryActionGoal,
    FollowJointTrajectoryGoal,
)
from geometry_msgs.msg import Twist  # type: ignore[import-not-found]
from nav_msgs.msg import Odometry  # type: ignore[import-not-found]
from sensor_msgs.msg import JointState  # type: ignore[import-not-found]
from trajectory_msgs.msg import JointTrajectoryPoint  # type: ignore[import-not-found]

# Debian's interpreter cannot import cotransport: the names of kinematics.ARM_JOINTS, again.
ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)
TRACE_JOINTS = ("torso_lift_joint", *ARM_JOINTS)
ARM_ACTION = "arm_controller/follow_joint_trajectory"
CMD_RATE_HZ = 20.0
CONNECT_TIMEOUT_S = 15.0
LISTEN_GRACE_S = 0.3
STATUS_NAMES = {
    value: name
    for name, value in vars(GoalStatus).items()
    if name.isupper() and isinstance(value, int)
}


class Recorder:
    """Keeps the /odom and /joint_states samples that arrive after ``start()``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t0: float | None = None
        self.odom: list[list[float]] = []
        self.wheels: list[list[float]] = []
        self.joints: list[list[float]] = []
        self.latest_joints: dict[str, float] = {}
        self._seen = threading.Event()
        rospy.Subscriber("odom", Odometry, self._on_odom, queue_size=1000)
        rospy.Subscriber("joint_states", JointState, self._on_joints, queue_size=1000)

    def wait_for_data(self) -> None:
        """Block until both topics have delivered, or exit with a message."""
        if not self._seen.wait(CONNECT_TIMEOUT_S):
            raise SystemExit("fetch_probe: no /odom and /joint_states within the timeout")

    def start(self) -> float:
        """Start recording; returns the ROS time that becomes t = 0."""
        with self._lock:
            self._t0 = rospy.get_time()
            return self._t0

    def _on_odom(self, msg: Odometry) -> None:
        with self._lock:
            if self.latest_joints:
                self._seen.set()
            if self._t0 is None:
                return
            q = msg.pose.pose.orientation
            self.odom.append(
                [
                    msg.header.stamp.to_sec() - self._t0,
                    msg.pose.pose.position.x,
                    msg.pose.pose.position.y,
                    q.z,
                    q.w,
                    msg.twist.twist.linear.x,
                    msg.twist.twist.angular.z,
                ]
            )

    def _on_joints(self, msg: JointState) -> None:
        position = dict(zip(msg.name, msg.position, strict=True))
        with self._lock:
            self.latest_joints = position
            if self._t0 is None:
                return
            t_s = msg.header.stamp.to_sec() - self._t0
            self.wheels.append([t_s, position["l_wheel_joint"], position["r_wheel_joint"]])
            self.joints.append([t_s, *(position[j] for j in TRACE_JOINTS)])

    def since(self, t0: float) -> float:
        """ROS time now relative to ``t0``."""
        return float(rospy.get_time()) - t0

    def current_joints(self) -> dict[str, float]:
        """The latest /joint_states positions by joint name."""
        with self._lock:
            return dict(self.latest_joints)

    def samples(self) -> dict[str, list[list[float]]]:
        """Copies of the samples recorded so far."""
        with self._lock:
            return {
                "odom": list(self.odom),
                "wheels": list(self.wheels),
                "joints": list(self.joints),
            }


def run_base(args: argparse.Namespace, recorder: Recorder) -> dict[str, Any]:
    """Drive the base, then fall silent, recording odometry throughout."""
    pub = rospy.Publisher("cmd_vel", Twist, queue_size=10)
    deadline = rospy.get_time() + CONNECT_TIMEOUT_S
    while pub.get_num_connections() == 0:
        if rospy.get_time() > deadline:
            raise SystemExit("fetch_probe: nobody subscribes to /cmd_vel")
        rospy.sleep(0.01)
    command = Twist()
    command.linear.x = args.linear
    command.angular.z = args.angular
    rate = rospy.Rate(CMD_RATE_HZ)
    t0 = recorder.start()
    while recorder.since(t0) < args.drive_s:
        pub.publish(command)
        rate.sleep()
    t_stop = recorder.since(t0)
    rospy.sleep(args.silence_s)
    samples = recorder.samples()
    return {"t_stop": t_stop, "odom": samples["odom"], "wheels": samples["wheels"]}


def _goal(spec: dict[str, Any], current: dict[str, float]) -> FollowJointTrajectoryGoal:
    positions = dict(spec["positions"])
    if spec.get("complete", True):
        positions = {j: positions.get(j, current[j]) for j in ARM_JOINTS}
    goal = FollowJointTrajectoryGoal()
    goal.trajectory.joint_names = list(positions)
    goal.trajectory.points = [
        JointTrajectoryPoint(
            positions=list(positions.values()),
            time_from_start=rospy.Duration.from_sec(spec["duration_s"]),
        )
    ]
    return goal


def run_arm(args: argparse.Namespace, recorder: Recorder) -> dict[str, Any]:
    """Send the goals on schedule and wait for all of them to end."""
    specs = sorted(json.loads(args.goals), key=lambda s: s.get("at_s", 0.0))
    client = actionlib.ActionClient(ARM_ACTION, FollowJointTrajectoryAction)
    if not client.wait_for_server(rospy.Duration.from_sec(CONNECT_TIMEOUT_S)):
        raise SystemExit(f"fetch_probe: no action server at {ARM_ACTION}")
    t0 = recorder.start()
    handles = []
    for spec in specs:
        while recorder.since(t0) < spec.get("at_s", 0.0):
            rospy.sleep(0.005)
        handles.append(client.send_goal(_goal(spec, recorder.current_joints())))
    deadline = rospy.get_time() + args.timeout_s
    while any(h.get_comm_state() != actionlib.CommState.DONE for h in handles):
        if rospy.get_time() > deadline:
            break
        rospy.sleep(0.01)
    rospy.sleep(args.settle_s)
    goals = []
    for handle in handles:
        result = handle.get_result()
        goals.append(
            {
                "status": STATUS_NAMES.get(handle.get_goal_status(), "UNKNOWN"),
                "done": handle.get_comm_state() == actionlib.CommState.DONE,
                "error_code": None if result is None else result.error_code,
                "error_string": None if result is None else result.error_string,
            }
        )
    return {
        "goals": goals,
        "joint_names": list(TRACE_JOINTS),
        "joints": recorder.samples()["joints"],
    }


class Listener:
    """Records what is sent to the robot: /cmd_vel, arm goals and cancels, arm positions."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.cmd_vel: list[list[float]] = []
        self.goals: list[dict[str, Any]] = []
        self.cancels: list[float] = []
        self.joints: list[list[float]] = []
        self._subscribers = [
            rospy.Subscriber("cmd_vel", Twist, self._on_cmd_vel, queue_size=1000),
            rospy.Subscriber(
                f"{ARM_ACTION}/goal",
                FollowJointTrajectoryActionGoal,
                self._on_goal,
                queue_size=1000,
            ),
            rospy.Subscriber(f"{ARM_ACTION}/cancel", GoalID, self._on_cancel, queue_size=1000),
        ]
        rospy.Subscriber("joint_states", JointState, self._on_joints, queue_size=1000)

    def wait_connected(self) -> None:
        """Block until someone publishes /cmd_vel and the arm goals (the bridge is up)."""
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while any(s.get_num_connections() == 0 for s in self._subscribers[:2]):
            if time.monotonic() > deadline:
                raise SystemExit("fetch_probe: nobody publishes /cmd_vel and arm goals")
            time.sleep(0.01)
        # The subscriber counts a connection before the publisher's side has added it, and a
        # message sent in between would be lost; give the publisher that moment.
        time.sleep(LISTEN_GRACE_S)

    def _on_cmd_vel(self, msg: Twist) -> None:
        with self._lock:
            self.cmd_vel.append([time.time(), msg.linear.x, msg.angular.z])

    def _on_goal(self, msg: FollowJointTrajectoryActionGoal) -> None:
        trajectory = msg.goal.trajectory
        order = [list(trajectory.joint_names).index(j) for j in ARM_JOINTS]
        points = [
            {
                "t_s": p.time_from_start.to_sec(),
                "positions": [p.positions[i] for i in order],
                "velocities": [p.velocities[i] for i in order] if p.velocities else [],
            }
            for p in trajectory.points
        ]
        stamp = trajectory.header.stamp.to_sec()
        with self._lock:
            self.goals.append({"t": time.time(), "stamp": stamp, "points": points})

    def _on_cancel(self, msg: GoalID) -> None:
        with self._lock:
            self.cancels.append(time.time())

    def _on_joints(self, msg: JointState) -> None:
        position = dict(zip(msg.name, msg.position, strict=True))
        with self._lock:
            self.joints.append([time.time(), *(position[j] for j in ARM_JOINTS)])

    def report(self) -> dict[str, Any]:
        with self._lock:
            return {
                "cmd_vel": list(self.cmd_vel),
                "goals": list(self.goals),
                "cancels": list(self.cancels),
                "joints": list(self.joints),
            }


def run_listen(args: argparse.Namespace) -> dict[str, Any]:
    """Record for ``--duration-s`` after announcing readiness, or until ``--until-file``
    exists (the test says when it has seen enough)."""
    listener = Listener()
    listener.wait_connected()
    sys.stdout.write(json.dumps({"ready": True}) + "\n")
    sys.stdout.flush()
    end = time.monotonic() + args.duration_s
    while time.monotonic() < end and not (args.until_file and os.path.exists(args.until_file)):
        time.sleep(0.01)
    return listener.report()


def main(argv: list[str] | None = None) -> None:
    """Parse the command, run it, print the JSON report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    base = commands.add_parser("base")
    base.add_argument("--linear", type=float, default=0.0, help="m/s")
    base.add_argument("--angular", type=float, default=0.0, help="rad/s")
    base.add_argument("--drive-s", type=float, default=1.0)
    base.add_argument("--silence-s", type=float, default=1.0)
    arm = commands.add_parser("arm")
    arm.add_argument("--goals", required=True, help="JSON list of goal specs")
    arm.add_argument("--timeout-s", type=float, default=10.0)
    arm.add_argument("--settle-s", type=float, default=0.2)
    listen = commands.add_parser("listen")
    listen.add_argument("--duration-s", type=float, default=2.0)
    listen.add_argument("--until-file", help="end early once this file exists")
    args = parser.parse_args(argv)

    rospy.init_node("fetch_probe", anonymous=True, disable_signals=True)
    if args.command == "listen":
        report = run_listen(args)
        sys.stdout.write(json.dumps(report) + "\n")
        sys.stdout.flush()
        rospy.signal_shutdown("probe done")
        return
    recorder = Recorder()
    recorder.wait_for_data()
    report = run_base(args, recorder) if args.command == "base" else run_arm(args, recorder)
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    sys.stdout.flush()
    rospy.signal_shutdown("probe done")


if __name__ == "__main__":
    main()
