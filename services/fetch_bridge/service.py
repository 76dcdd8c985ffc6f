"""Fetch bridge service: one real Fetch over ROS 1, on exactly the sim's Zenoh keys.

For the robot ``--robot NAME`` it answers run setups on ``cotransport/<robot>/robot/setup``,
publishes ``cotransport/<robot>/state`` and ``cotransport/<robot>/human``, executes
``cotransport/<robot>/command`` on the robot (lockstep: one period τ = 0.1 s per command;
realtime: a 10 Hz clock) and obeys the latching e-stop on ``cotransport/<robot>/estop``.
Every command is clipped to the Fetch's limits (``--speed-scale`` lowers them), and a
watchdog stops the robot when valid commands stop for ``--watchdog-s``.

ROS comes from Debian's ``/usr/lib/python3/dist-packages``, appended to this interpreter's
path at start-up (after the venv's), and the control_msgs classes are generated with
Debian's python3 into a cache folder on first start (services/fetch_bridge/README.md).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cotransport.errors import ParameterError
from cotransport.numerics.kinematics import CARRY_POSTURE, DEFAULT_TORSO_HEIGHT_M, FetchKinematics
from cotransport.runtime import robot_side, zenoh_config
from cotransport.runtime.process import exit_now, serve
from cotransport.runtime.tracking import (
    STALE_S,
    Calibration,
    HandleLostError,
    HandleTracker,
    TrackerLimits,
    matrix_of_pose,
)
from cotransport.wire import auth, keys, operators

from . import ros_env
from .bridge import Bridge, BridgeConfig, RobotDataError

if TYPE_CHECKING:
    from .ros_robot import RosFetch
from .safety import CommandRefusedError

log = logging.getLogger("cotransport.fetch_bridge")

#: Exit statuses: bad options, ROS not usable (install or set up), robot not reachable or
#: not ready (or ROS shut the node down).
EXIT_USAGE = 1
EXIT_NO_ROS = 2
EXIT_NO_ROBOT = 3

#: Arm speed of --go-to-carry (rad/s, before --speed-scale).
CARRY_SPEED_RADPS = 0.3
#: Closing joins the bridge's threads (2 s each at most) after the robot is stopped.
CLOSE_TIMEOUT_S = 8.0


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{text} is not a positive number")
    return value


def _scale(text: str) -> float:
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not in (0, 1]")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport-fetch-bridge", description=__doc__)
    parser.add_argument("--robot", required=True, help="robot name in the keys")
    safety = parser.add_argument_group("safety")
    safety.add_argument(
        "--watchdog-s",
        type=_positive,
        default=0.25,
        help="stop the robot after this long without a valid command (default 0.25)",
    )
    safety.add_argument(
        "--speed-scale",
        type=_scale,
        default=1.0,
        help="factor in (0, 1] on every speed limit (default 1; 0.2 for a first test)",
    )
    safety.add_argument("--arm-only", action="store_true", help="never move the base")
    safety.add_argument(
        "--posture-tolerance-rad",
        type=_positive,
        default=0.05,
        help="how far the arm may be from the carry posture at setup (default 0.05)",
    )
    safety.add_argument(
        "--go-to-carry",
        action="store_true",
        help="move the arm slowly to the carry posture before serving",
    )
    safety.add_argument(
        "--estop-keys",
        type=Path,
        help="JSON file of operator names to keys: an e-stop is then released only by the "
        f"operator who engaged it, in a signed message (default ${operators.ENV_KEYS}; "
        "without, anyone on the bus can release one)",
    )
    tracking = parser.add_argument_group("the tracked human (services/fetch_bridge/README.md)")
    tracking.add_argument(
        "--tracker-topic",
        help="geometry_msgs/PoseStamped topic of the human's handle (a motion-capture "
        "client's, e.g. /vrpn_client_node/handle/pose); with it the bridge takes only runs "
        "whose human is 'tracked'",
    )
    tracking.add_argument(
        "--tracker-calibration",
        type=Path,
        help="the tracker's calibration (JSON: frame, tracker_to_odom, handle_to_ee); "
        "default: poses in frame 'world', which is the robot's odometry frame",
    )
    tracking.add_argument(
        "--tracker-stale-s",
        type=_positive,
        default=STALE_S,
        help=f"stop the robot after this long without a handle pose (default {STALE_S})",
    )
    tracking.add_argument(
        "--calibrate-tracker",
        type=Path,
        metavar="FILE",
        help="with the gripper touching the tracked body, write the calibration that places "
        "the tracker's frame into FILE, then exit",
    )
    tracking.add_argument(
        "--calibrate-handle",
        type=Path,
        metavar="FILE",
        help="with the object held by the gripper and the person, add the handle's offset "
        "to the calibration in FILE, then exit",
    )
    tracking.add_argument(
        "--tracker-frame",
        default="world",
        help="the frame id of the tracker's poses, for --calibrate-tracker (default world)",
    )
    ros = parser.add_argument_group("ROS 1")
    ros.add_argument(
        "--ros-dist-packages",
        type=Path,
        help="Debian's Python folder with rospy (default /usr/lib/python3/dist-packages, "
        "or $COTRANSPORT_ROS_DIST_PACKAGES)",
    )
    ros.add_argument(
        "--ros-python",
        type=Path,
        help="Debian's python3, which generates control_msgs (default /usr/bin/python3)",
    )
    ros.add_argument(
        "--ros-gen",
        type=Path,
        help="folder of the generated control_msgs, generated there if missing "
        "(default ~/.cache/cotransport/ros_gen-<hash>)",
    )
    ros.add_argument("--arm-action", default="arm_controller/follow_joint_trajectory")
    ros.add_argument(
        "--torso-m",
        type=float,
        default=DEFAULT_TORSO_HEIGHT_M,
        help="torso height of the model, which must be the planner's too (default "
        f"{DEFAULT_TORSO_HEIGHT_M} m); a run is refused unless the torso is there",
    )
    ros.add_argument(
        "--ros-timeout-s",
        type=_positive,
        default=30.0,
        help="how long to wait for the robot's topics and action server (default 30)",
    )
    ros.add_argument(
        "--check-ros",
        action="store_true",
        help="only check that ROS 1 and control_msgs are usable, then exit",
    )
    zenoh_config.add_arguments(parser)
    return parser


class BridgeService:
    """What the bridge declared on its session, closed in the order that leaves the robot
    still: the bridge first (its runs ended, a zero Twist, the arm held: nothing that comes
    in after can move it), then the keys, then ROS."""

    def __init__(
        self,
        robot: RosFetch,
        bridge: Bridge,
        publishers: zenoh_config.Publishers,
        entities: list[Any],
        tracker: HandleTracker | None,
        name: str,
    ) -> None:
        self.robot, self.bridge, self.publishers = robot, bridge, publishers
        self.entities, self.tracker, self.name = entities, tracker, name

    def close(self) -> None:
        self.bridge.close()  # before anything that may block on a router that is gone
        for entity in self.entities:
            entity.undeclare()
        if self.tracker is not None:
            log.info("robot %s: handle poses: %s", self.name, self.tracker.summary())
        self.publishers.close()
        time.sleep(0.1)  # let the last zero Twist and hold goal leave before ROS goes down
        self.robot.shutdown("cotransport fetch bridge exits")


def _fail(status: int, message: str) -> int:
    print(f"cotransport-fetch-bridge: {message}", file=sys.stderr, flush=True)
    return status


def _calibrate(
    robot: RosFetch, kinematics: FetchKinematics, calibration: Calibration, args: Any
) -> int:
    """Measure one correspondence (the gripper's pose, the tracker's), write the file."""
    raw = HandleTracker(Calibration(frame=calibration.frame))  # h as the tracker gives it
    robot.track_handle(args.tracker_topic, raw, args.robot)
    time.sleep(1.0)  # hold still: the latest pose after a second counts
    try:
        handle = raw.handle()
        reading = robot.read()
    except HandleLostError as exc:
        return _fail(EXIT_NO_ROBOT, f"{exc} on {args.tracker_topic}")
    if not reading.age_s <= 0.5:
        return _fail(EXIT_NO_ROBOT, f"robot data {reading.age_s:.3f} s old")
    theta = np.concatenate([[reading.odom_yaw_rad], reading.arm_rad])
    gripper = matrix_of_pose(kinematics.ee_pose(np.asarray(reading.odom_xy), theta))
    if args.calibrate_tracker:
        path = args.calibrate_tracker
        result = Calibration(calibration.frame, Calibration.placing_tracker(gripper, handle))
    else:
        path = args.calibrate_handle
        offset = calibration.placing_handle(gripper, handle)
        result = Calibration(calibration.frame, calibration.tracker_to_odom, offset)
    path.write_text(result.to_json() + "\n")
    print(f"wrote {path}:\n{result.to_json()}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    for sig in (signal.SIGTERM, signal.SIGINT):  # nothing moves yet: exit at once, status 0
        signal.signal(sig, lambda *_: exit_now(0))
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        config = BridgeConfig(
            robot=args.robot,
            watchdog_s=args.watchdog_s,
            speed_scale=args.speed_scale,
            arm_only=args.arm_only,
            posture_tolerance_rad=args.posture_tolerance_rad,
            estop_keys=operators.keys_from(args.estop_keys),
        )
        kinematics = FetchKinematics(torso_height_m=args.torso_m)
        calibrating = args.calibrate_tracker or args.calibrate_handle
        if args.calibrate_handle:
            calibration = Calibration.load(args.calibrate_handle)
        elif args.tracker_calibration:
            calibration = Calibration.load(args.tracker_calibration)
        else:
            calibration = Calibration(frame=args.tracker_frame)
        if (args.tracker_calibration or calibrating) and not args.tracker_topic:
            raise ParameterError("--tracker-topic", "the tracker's topic", None)
        limits = TrackerLimits(stale_s=args.tracker_stale_s)
    except ParameterError as exc:
        return _fail(EXIT_USAGE, str(exc))
    try:
        env = ros_env.prepare(args.ros_dist_packages, args.ros_python, args.ros_gen)
    except ros_env.RosUnavailableError as exc:
        return _fail(EXIT_NO_ROS, str(exc))
    how = "generated into" if env.generated else "found in"
    log.info("ROS 1 from %s; control_msgs %s %s", env.dist_packages, how, env.ros_gen)
    if args.check_ros:
        print(f"ROS 1 usable: rospy from {env.dist_packages}, control_msgs {how} {env.ros_gen}")
        return 0

    import zenoh

    from .ros_robot import RosFetch  # rospy is importable only now

    console = logging.getLogger().handlers[:]
    try:
        robot = RosFetch(args.arm_action)
        # rospy points the root logger at its own log file; the console keeps ours too.
        root = logging.getLogger()
        for handler in console:
            if handler not in root.handlers:
                root.addHandler(handler)
        robot.wait_ready(args.ros_timeout_s)
    except (ros_env.RosUnavailableError, RobotDataError) as exc:
        return _fail(EXIT_NO_ROBOT, str(exc))
    if calibrating:
        status = _calibrate(robot, kinematics, calibration, args)
        robot.shutdown("cotransport fetch bridge calibrated")
        exit_now(status)
    tracker = None
    if args.tracker_topic:
        tracker = HandleTracker(calibration, limits)
        robot.track_handle(args.tracker_topic, tracker, args.robot)

    halted = threading.Event()  # a signal while starting
    started: list[Bridge] = []

    def build(session: zenoh.Session) -> BridgeService:
        publishers = zenoh_config.Publishers(session)
        bridge = Bridge(robot, config, publishers, kinematics=kinematics, tracker=tracker)
        bridge.start()
        started.append(bridge)
        # The e-stop first: it must work before anything can move the robot.
        entities: list[Any] = [
            session.declare_subscriber(
                keys.estop(args.robot),
                lambda s: bridge.handle_estop(s.payload, auth.attachment_of(s)),
            ),
        ]
        if args.go_to_carry:
            try:
                duration_s = bridge.move_arm_to(
                    np.array(CARRY_POSTURE[1:]), CARRY_SPEED_RADPS * args.speed_scale
                )
                halted.wait(duration_s + 0.5)
            except (CommandRefusedError, RobotDataError) as exc:
                log.error("robot %s: not moved to the carry posture: %s", args.robot, exc)
        entities += robot_side.serve(session, bridge, args.robot)  # setups, then commands
        log.info(
            "fetch bridge ready: robot %s, watchdog %.3f s, speed scale %.2f%s; e-stop %s",
            args.robot,
            config.watchdog_s,
            config.speed_scale,
            ", arm only" if config.arm_only else "",
            f"released by its operator only ({', '.join(sorted(config.estop_keys))})"
            if config.estop_keys
            else "released by anyone on the bus (no --estop-keys)",
        )
        if tracker is not None:
            log.info(
                "robot %s: the human is tracked on %s (frame %r, stale after %.3f s)",
                args.robot,
                args.tracker_topic,
                calibration.frame,
                limits.stale_s,
            )
        return BridgeService(robot, bridge, publishers, entities, tracker, args.robot)

    def failing() -> int:
        if robot.ok():
            return 0
        log.error("robot %s: ROS shut this node down; stopping", args.robot)
        return EXIT_NO_ROBOT

    def stop_starting() -> None:
        """A signal while the bridge starts (the arm perhaps on its way to the carry
        posture): hold the arm and stop the base, then let ROS go."""
        halted.set()
        for bridge in started:
            bridge.close()
        robot.shutdown("cotransport fetch bridge stopped while starting")

    serve(
        zenoh_config.from_args(args), "fetch bridge", build, close_timeout_s=CLOSE_TIMEOUT_S,
        failing=failing, stopped_while_building=stop_starting,
    )  # fmt: skip
