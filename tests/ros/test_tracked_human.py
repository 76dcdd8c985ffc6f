"""The person at the other end, on the robot side: the bridge follows a walk measured by a
tracker (``fake_tracker.py`` on Debian's rosmaster, PoseStamped in a frame of its own),
refuses what the tracker gets wrong, stops when it goes quiet, and measures its calibration
from the gripper touching the handle."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cotransport.numerics.kinematics import CARRY_POSTURE
from cotransport.runtime.remote import RunError
from cotransport.spec import RunSpec

from .bridge_helpers import BRIDGE_MODULE, KIN, ROBOT, PlannerClient
from .conftest import FAKE_TRACKER, BridgeStarter, RosGraph, ros_client_env

#: The tracker's frame in the robot's odometry frame (T) and the gripper in the handle's
#: frame (O), as a lab would measure them; built with SciPy, not with the project's code.
TRACKER_IN_ODOM = np.eye(4)
TRACKER_IN_ODOM[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
TRACKER_IN_ODOM[:3, 3] = [2.0, -1.0, 0.1]
GRIPPER_IN_HANDLE = np.eye(4)
GRIPPER_IN_HANDLE[:3, :3] = Rotation.from_euler("x", 10, degrees=True).as_matrix()
GRIPPER_IN_HANDLE[:3, 3] = [0.05, 0.0, 0.0]
STALE_S = 0.3
#: How late a stop may be seen across processes (s): room for a loaded machine's delivery and
#: scheduling, still far below a stalled watchdog's seconds.
LATENCY_S = 0.3
QUIET_AFTER_S = 4.0


def matrix(pose: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("ZYX", pose[[5, 4, 3]]).as_matrix()  # Rz·Ry·Rx
    out[:3, 3] = pose[:3]
    return out


def entry(m: np.ndarray) -> dict[str, list[float]]:
    return {
        "xyz": m[:3, 3].tolist(),
        "quat_xyzw": Rotation.from_matrix(m[:3, :3]).as_quat().tolist(),
    }


def tracker_poses(gripper_poses: np.ndarray, offset: np.ndarray) -> list[list[float]]:
    """What the tracker sees, [x, y, z, qx, qy, qz, qw] in its frame, when the gripper
    should be at ``gripper_poses`` (odometry frame): h = T⁻¹ · r · O⁻¹."""
    out = []
    for pose in gripper_poses:
        h = np.linalg.inv(TRACKER_IN_ODOM) @ matrix(pose) @ np.linalg.inv(offset)
        out.append([*h[:3, 3], *Rotation.from_matrix(h[:3, :3]).as_quat()])
    return out


def write_walk(path: Path, poses: list[list[float]]) -> Path:
    path.write_text(json.dumps({"poses": poses}))
    return path


def carry_pose() -> np.ndarray:
    return KIN.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))


def test_the_robot_follows_the_tracked_person_and_stops_when_the_tracker_goes_quiet(
    start_bridge: BridgeStarter, tmp_path: Path
) -> None:
    calibration = tmp_path / "calibration.json"
    calibration.write_text(
        json.dumps(
            {
                "frame": "mocap",
                "tracker_to_odom": entry(TRACKER_IN_ODOM),
                "handle_to_ee": entry(GRIPPER_IN_HANDLE),
            }
        )
    )
    bridge = start_bridge(
        "--tracker-topic", "/handle/pose", "--tracker-calibration", str(calibration),
        workers=2, services=("predictor",),
    )  # fmt: skip
    # The person walks the slalom from the gripper (the fake Fetch's odometry starts at the
    # origin, so its frame is the run's), seen by a tracker that gets things wrong.
    walk = RunSpec(trajectory="slalom", n_points=120).nominal(KIN)
    walk_file = write_walk(tmp_path / "walk.json", tracker_poses(walk, GRIPPER_IN_HANDLE))
    tracker = bridge.graph.start_probe(
        "--walk", str(walk_file), "--noise-m", "0.002", "--dropouts", "2.0:0.15",
        "--wrong-frame-every", "25", "--outlier-every", "40", "--nan-every", "60",
        "--quiet-after-s", str(QUIET_AFTER_S), "--duration-s", "60",
        script=FAKE_TRACKER,
    )  # fmt: skip
    tracker.wait_ready()
    listen = bridge.graph.start_probe("listen", "--duration-s", "20")
    listen.wait_ready()
    planner = PlannerClient(bridge.endpoint)
    try:
        assert planner.pool.wait_for(2, 30.0)
        with pytest.raises(RunError) as halted:
            planner.run(human="tracked", reference="predicted", trajectory="slalom", n_points=120)
    finally:
        planner.close()
    sent = tracker.report()
    moves = listen.report()
    assert "halted the run: tracker: no handle pose for 0.3" in str(halted.value)

    # The gripper followed the tracked handle, and the handle is where the person was.
    (run_id,) = {run for run, _ in planner.humans}
    steps = sorted(t for run, t in planner.humans if (run, t) in planner.states)
    ee = np.array([planner.states[(run_id, t)]["ee_pose"][:3] for t in steps])
    hand = np.array([planner.humans[(run_id, t)]["pose"][:3] for t in steps])
    error = np.linalg.norm(ee - hand, axis=1)[1:]
    rms = float(np.sqrt(np.mean(error**2)))
    off_walk = np.min(np.linalg.norm(hand[:, None] - walk[None, :, :3], axis=2), axis=1)
    print(
        f"tracked person on the fake Fetch: {len(steps)} steps, EE RMS {rms:.4f} m, max "
        f"{error.max():.4f} m; handle off the walk at most {off_walk.max():.4f} m"
    )
    assert len(steps) > 15  # 4 s of walking
    # The person walks in real time and a lockstep step takes τ plus the planning: 4.6 cm
    # RMS at load 5, 18 cm when the planner's workers miss their deadlines; a frame or
    # calibration error costs metres (and the handle check below catches it to 2 cm).
    assert rms < 0.25
    assert off_walk.max() < 0.02  # noise 2 mm, 1.8 cm between the walk's poses

    # Stopped within the staleness limit of the last pose, and never moved again.
    twists = moves["cmd_vel"]
    last_pose = sent["last_good_unix"]
    stop = next(t for t in twists if t[0] > last_pose and t[1:] == [0.0, 0.0])
    latency_s = stop[0] - last_pose
    print(f"tracker quiet: zero Twist {latency_s:.3f} s after its last pose (limit {STALE_S})")
    assert STALE_S - 0.01 <= latency_s <= STALE_S + LATENCY_S
    assert not [t for t in twists if t[0] > stop[0] and t[1:] != [0.0, 0.0]]

    # What the tracker got wrong was refused and counted (the subscriber keeps the latest
    # pose only, so a starved bridge may not see every one).
    print(f"the tracker sent {sent['sent']}")
    log = bridge.log()
    assert "E-STOP engaged by the bridge (tracker: no handle pose" in log
    counts = dict(
        item.rsplit(" ", 1)
        for item in log.split("handle poses at the halt: ")[1].splitlines()[0].split(", ")
    )
    print(f"the bridge counted {counts}")
    for counted, kind in [
        ("wrong_frame", "wrong_frame"),
        ("non_finite", "nan"),
        ("jump", "outlier"),
    ]:
        assert 0 < int(counts[counted]) <= sent["sent"][kind]


def calibrate(graph: RosGraph, ros_gen: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", BRIDGE_MODULE, "--robot", ROBOT, "--ros-gen", str(ros_gen),
         "--tracker-topic", "/handle/pose", *args],
        env={**os.environ, **ros_client_env(graph)},
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


def test_calibration_from_the_gripper_touching_the_handle(
    carrying_fetch: RosGraph, ros_gen_dir: Path, tmp_path: Path
) -> None:
    """Touching the tracked body gives T; holding the object with it in place gives O."""
    target = tmp_path / "calibration.json"
    touch = write_walk(tmp_path / "touch.json", tracker_poses(carry_pose()[None], np.eye(4)))
    tracker = carrying_fetch.start_probe(
        "--walk", str(touch), "--duration-s", "20", "--noise-m", "0.0005", script=FAKE_TRACKER
    )
    tracker.wait_ready()
    done = calibrate(carrying_fetch, ros_gen_dir, "--tracker-frame", "mocap",
                     "--calibrate-tracker", str(target))  # fmt: skip
    assert done.returncode == 0, done.stderr
    carrying_fetch.stop_background()
    measured: dict[str, Any] = json.loads(target.read_text())
    assert measured["frame"] == "mocap"
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(measured["tracker_to_odom"]["quat_xyzw"]).as_matrix()
    T[:3, 3] = measured["tracker_to_odom"]["xyz"]
    print(f"T measured within {np.abs(T - TRACKER_IN_ODOM).max():.2e} of the true one")
    np.testing.assert_allclose(T, TRACKER_IN_ODOM, atol=0.003)  # the tracker's 0.5 mm noise

    hold = write_walk(tmp_path / "hold.json", tracker_poses(carry_pose()[None], GRIPPER_IN_HANDLE))
    tracker = carrying_fetch.start_probe(
        "--walk", str(hold), "--duration-s", "20", script=FAKE_TRACKER
    )
    tracker.wait_ready()
    done = calibrate(carrying_fetch, ros_gen_dir, "--calibrate-handle", str(target))
    assert done.returncode == 0, done.stderr
    measured = json.loads(target.read_text())
    O = np.eye(4)  # noqa: E741 (the paper-style name of the offset)
    O[:3, :3] = Rotation.from_quat(measured["handle_to_ee"]["quat_xyzw"]).as_matrix()
    O[:3, 3] = measured["handle_to_ee"]["xyz"]
    np.testing.assert_allclose(O, GRIPPER_IN_HANDLE, atol=0.005)


def test_two_publishers_of_the_handle_are_refused(
    carrying_fetch: RosGraph, ros_gen_dir: Path, tmp_path: Path
) -> None:
    """A second node on the tracker's topic (a stray tracker, or one that would lead the
    robot away slowly) is a conflict: the bridge will not take the handle from either."""
    touch = write_walk(tmp_path / "touch.json", tracker_poses(carry_pose()[None], np.eye(4)))
    for _ in range(2):
        node = carrying_fetch.start_probe(
            "--walk", str(touch), "--duration-s", "20", script=FAKE_TRACKER
        )
        node.wait_ready()
    done = calibrate(carrying_fetch, ros_gen_dir, "--tracker-frame", "mocap",
                     "--calibrate-tracker", str(tmp_path / "calibration.json"))  # fmt: skip
    assert done.returncode == 3, done.stderr
    assert "two sources publish the handle" in done.stderr


def test_a_pose_stamped_in_2106_does_not_halt_the_run(
    start_bridge: BridgeStarter, tmp_path: Path
) -> None:
    """One pose of the tracker stamped at ROS time's last second (a clock glitch, or a
    node speaking with its caller id) is refused, and the person's next poses are taken:
    the run ends at its last step, not in a halt 0.3 s later."""
    bridge = start_bridge(
        "--tracker-topic", "/handle/pose", "--tracker-frame", "mocap",
        workers=1, services=("predictor",),
    )  # fmt: skip
    walk = RunSpec(trajectory="slalom", n_points=80).nominal(KIN)
    # no calibration: the tracker's frame is the odometry frame, the handle the gripper
    poses = [[*p[:3], *Rotation.from_matrix(matrix(p)[:3, :3]).as_quat()] for p in walk]
    tracker = bridge.graph.start_probe(
        "--walk", str(write_walk(tmp_path / "walk.json", poses)), "--far-stamp-at-s", "0.5",
        "--duration-s", "120", script=FAKE_TRACKER,
    )  # fmt: skip
    tracker.wait_ready()
    planner = PlannerClient(bridge.endpoint)
    try:
        assert planner.pool.wait_for(1, 30.0)
        _, outcome = planner.run(
            human="tracked", reference="predicted", trajectory="slalom", n_points=30
        )
    finally:
        planner.close()
    assert outcome.steps == 29
    assert "handle pose refused: far stamp" in bridge.log()
