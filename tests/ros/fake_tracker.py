#!/usr/bin/python3
"""A stand-in for a motion-capture client: a person's walk as geometry_msgs/PoseStamped.

It publishes the handle's pose at ``--rate-hz`` (100 Hz, as ``vrpn_client_ros`` and
``mocap_optitrack`` do) on ``--topic``, in the tracker's frame ``--frame``, from a walk file
(JSON: ``{"poses": [[x, y, z, qx, qy, qz, qw], ...]}``, one pose every 0.1 s of the walk,
positions interpolated between them). The person holds the first pose until the robot first
moves (a non-zero Twist on /cmd_vel), then walks. Like a real tracker it gets things wrong,
on request: Gaussian noise on the position, dropouts, poses in another frame, outliers half
a metre off, NaNs, a pose stamped in 2106; and with ``--quiet-after-s`` it goes silent for
good that long after the walk began. It prints ``{"ready": true}`` once publishing, and at
the end one JSON line: what it sent, and the Unix time of the last pose a tracker should
accept.

    PYTHONPATH=services/fetch_bridge/ros_gen /usr/bin/python3 tests/ros/fake_tracker.py \\
        --walk walk.json --duration-s 20
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import threading
import time

# Debian's ROS 1 packages ship no type information.
import rospy  # type: ignore[import-not-found]
from geometry_msgs.msg import PoseStamped, Twist  # type: ignore[import-not-found]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--walk", required=True)
    parser.add_argument("--topic", default="/handle/pose")
    parser.add_argument("--frame", default="mocap")
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--duration-s", type=float, default=30.0)
    parser.add_argument("--noise-m", type=float, default=0.0)
    parser.add_argument("--dropouts", default="", help="start_s:length_s,... of the walk")
    parser.add_argument("--wrong-frame-every", type=int, default=0)
    parser.add_argument("--outlier-every", type=int, default=0)
    parser.add_argument("--nan-every", type=int, default=0)
    parser.add_argument("--quiet-after-s", type=float, default=math.inf)
    parser.add_argument(
        "--far-stamp-at-s", type=float, default=math.inf, help="one pose stamped in 2106, then"
    )
    parser.add_argument("--walk-now", action="store_true", help="walk without waiting")
    args = parser.parse_args(rospy.myargv()[1:])
    with open(args.walk) as f:
        poses = json.load(f)["poses"]
    dropouts = [tuple(map(float, d.split(":"))) for d in args.dropouts.split(",") if d]

    rospy.init_node("fake_tracker", anonymous=True, disable_signals=True)
    publisher = rospy.Publisher(args.topic, PoseStamped, queue_size=10, tcp_nodelay=True)
    moving = threading.Event()
    if args.walk_now:
        moving.set()

    def on_twist(msg: Twist) -> None:
        if msg.linear.x != 0.0 or msg.angular.z != 0.0:
            moving.set()

    rospy.Subscriber("/cmd_vel", Twist, on_twist, queue_size=10)
    rng = random.Random(5)
    sent = {"good": 0, "wrong_frame": 0, "outlier": 0, "nan": 0, "dropped": 0, "far_stamp": 0}
    last_good_unix = 0.0
    walked_from = math.inf
    started = time.monotonic()
    print(json.dumps({"ready": True}), flush=True)
    n = 0
    while time.monotonic() - started < args.duration_s and not rospy.is_shutdown():
        now = time.monotonic()
        if moving.is_set():
            walked_from = min(walked_from, now)
        walked = max(now - walked_from, 0.0)
        if walked > args.quiet_after_s:
            break
        if any(start <= walked < start + length for start, length in dropouts):
            sent["dropped"] += 1
        else:
            k = min(walked / 0.1, len(poses) - 1.0)
            i = int(k)
            a, b = poses[i], poses[min(i + 1, len(poses) - 1)]
            w = k - i
            position = [a[j] + w * (b[j] - a[j]) + rng.gauss(0.0, args.noise_m) for j in range(3)]
            msg = PoseStamped()
            msg.header.stamp = rospy.Time.now()
            msg.header.frame_id = args.frame
            kind = "good"
            if args.wrong_frame_every and n % args.wrong_frame_every == args.wrong_frame_every - 1:
                msg.header.frame_id, kind = "camera", "wrong_frame"
            elif args.outlier_every and n % args.outlier_every == args.outlier_every // 2:
                position[0] += 0.5
                kind = "outlier"
            elif args.nan_every and n % args.nan_every == args.nan_every // 3:
                position[1] = math.nan
                kind = "nan"
            elif walked >= args.far_stamp_at_s and not sent["far_stamp"]:
                msg.header.stamp = rospy.Time(2**32 - 1)  # a clock glitch: the last ROS second
                kind = "far_stamp"
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
            o = msg.pose.orientation
            o.x, o.y, o.z, o.w = a[3:]
            publisher.publish(msg)
            sent[kind] += 1
            if kind == "good":
                last_good_unix = time.time()
            n += 1
        time.sleep(max(0.0, started + (n + sent["dropped"] + 1) / args.rate_hz - time.monotonic()))
    print(json.dumps({"sent": sent, "last_good_unix": last_good_unix}), flush=True)
    rospy.signal_shutdown("done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
