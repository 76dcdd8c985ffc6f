#!/usr/bin/env python3
"""Be the person at the other end: drive the human's handle from the keyboard, for the sim.

Publishes ``handle_pose`` messages on ``cotransport/<robot>/handle`` at 50 Hz, as a tracker
would, starting at the gripper of the carry posture (where a tracked run must start). The sim
takes them as the human of a run whose human is ``tracked``; so a lab rehearses with a person
before the robot moves::

    cotransport stack --robot fetch0 &        # or a sim, a predictor and pose workers
    python scripts/drive_handle.py --robot fetch0 --connect tcp/127.0.0.1:7447
    cotransport-planner run --robot fetch0 --human tracked --reference predicted \\
        --algorithms PO-HU --clock realtime --connect tcp/127.0.0.1:7447

Keys (hold to keep moving): w/s forward/back (x), a/d left/right (y), r/f up/down (z),
q/e turn left/right (yaw), space stop, x quit. Speeds: ``--speed`` (m/s, 0.2) and
``--turn-rate`` (rad/s, 0.5). Without a terminal, ``--walk NAME`` walks a built-in
trajectory at its own pace instead (``--walk slalom``), from the run's first state on, and
then stands at its end until interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterator

import numpy as np
import zenoh

from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import DT_S, TrajectoryName
from cotransport.runtime import zenoh_config
from cotransport.runtime.scene import quaternion_from_rpy
from cotransport.spec import RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract, now_us

PUBLISH_HZ = 50.0
#: A key moves the handle for this long after it was last seen (terminals repeat a held key
#: every 30-50 ms after a first pause of about 0.5 s).
KEY_HOLD_S = 0.6
#: Direction of each key: (x, y, z, yaw) in the world frame.
KEYS = {
    "w": (1, 0, 0, 0), "s": (-1, 0, 0, 0), "a": (0, 1, 0, 0), "d": (0, -1, 0, 0),
    "r": (0, 0, 1, 0), "f": (0, 0, -1, 0), "q": (0, 0, 0, 1), "e": (0, 0, 0, -1),
}  # fmt: skip


def message(contract: Contract, robot: str, pose: np.ndarray) -> bytes:
    return contract.encode(
        "handle_pose",
        {
            "robot": robot,
            "stamp_us": now_us(),
            "frame": "world",
            "position": [float(v) for v in pose[:3]],
            "orientation": list(quaternion_from_rpy(*(float(v) for v in pose[3:])).values()),
        },
    )


def walk_poses(name: str, going: threading.Event) -> Iterator[np.ndarray]:
    """A built-in trajectory's poses at their pace, interpolated to the publishing rate:
    its first pose until ``going`` is set (the run's first state), then the walk, then its
    last pose (the person stands) until interrupted."""
    poses = RunSpec(trajectory=name).nominal(FetchKinematics())
    while not going.is_set():
        yield poses[0]
    started = time.monotonic()
    while True:
        k = min((time.monotonic() - started) / DT_S, len(poses) - 1.0)
        i = int(k)
        yield poses[i] + (k - i) * (poses[min(i + 1, len(poses) - 1)] - poses[i])


def keyboard_poses(start: np.ndarray, speed: float, turn_rate: float) -> Iterator[np.ndarray]:
    """The handle as the keys move it, one pose per publishing period."""
    pose, direction, seen_s = start.copy(), np.zeros(4), -math.inf
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    try:
        last = time.monotonic()
        while True:
            if select.select([sys.stdin], [], [], 0.0)[0]:
                key = os.read(fd, 1).decode(errors="ignore").lower()
                if key == "x":
                    return
                if key == " ":
                    direction[:] = 0
                elif key in KEYS:
                    direction, seen_s = np.array(KEYS[key], dtype=float), time.monotonic()
            now = time.monotonic()
            if now - seen_s > KEY_HOLD_S:
                direction[:] = 0
            dt, last = now - last, now
            pose[:3] += speed * dt * direction[:3]
            pose[5] += turn_rate * dt * direction[3]
            yield pose
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--robot", default="fetch0")
    parser.add_argument("--speed", type=float, default=0.2, help="m/s while a key is held")
    parser.add_argument("--turn-rate", type=float, default=0.5, help="rad/s while q/e is held")
    parser.add_argument("--walk", choices=[t.value for t in TrajectoryName], help="walk this")
    zenoh_config.add_arguments(parser)
    args = parser.parse_args()
    if args.walk is None and not sys.stdin.isatty():
        parser.error("the keyboard needs a terminal; give --walk NAME to walk a trajectory")
    start = FetchKinematics().ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    contract = Contract()
    going = threading.Event()
    with zenoh.open(zenoh_config.from_args(args)) as session:
        session.declare_subscriber(keys.state(args.robot), lambda _: going.set())
        if args.walk:
            poses = walk_poses(args.walk, going)
        else:
            poses = keyboard_poses(start, args.speed, args.turn_rate)
        publisher = zenoh_config.declare_publisher(session, keys.handle(args.robot))
        print(f"handle of {args.robot} at {np.round(start[:3], 3).tolist()} m", file=sys.stderr)
        tick = time.monotonic()
        for n, pose in enumerate(poses):
            publisher.put(message(contract, args.robot, pose))
            if n % int(PUBLISH_HZ) == 0:
                where = f"handle {np.round(pose[:3], 3).tolist()} m, yaw {pose[5]:+.2f}"
                print(f"\r{where}  ", end="", file=sys.stderr, flush=True)
            tick += 1.0 / PUBLISH_HZ
            time.sleep(max(0.0, tick - time.monotonic()))
        publisher.undeclare()
    print(file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
