"""A tracked human through the sim: live handle poses on Zenoh, with what a tracker gets
wrong, a halt when they stop, and a recording of the run replayed as its path.

The walker is the test's own Zenoh session publishing ``handle_pose`` messages as a
tracker (or ``scripts/drive_handle.py``) does: the path's poses at 50 Hz, a pose every 0.1 s
of the walk, with tracker noise, poses in another frame, outliers and a NaN among them.
"""

from __future__ import annotations

import json
import math
import os
import pty
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from cotransport.apps.options import read_recording
from cotransport.apps.stack import Stack, local_stack
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.trajectories import PATH_COLUMNS, read_path_csv
from cotransport.runtime import zenoh_config
from cotransport.runtime.recording import SessionRecorder, read_messages, recorded_human
from cotransport.runtime.remote import RunError
from cotransport.spec import RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract, now_us

from .helpers import KIN, Planner, wait_until

ROBOT = "tracked0"
N_POINTS = 40
PUBLISH_HZ = 50.0


def quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """(x, y, z, w) of R = Rz(yaw)·Ry(pitch)·Rx(roll), written out independently of the
    project's own conversions."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


class Walker(threading.Thread):
    """Publishes a walk along ``poses`` (one every 0.1 s) as a tracker would, until stopped
    or ``quiet_after_s`` into the run; keeps every pose a good tracker would have sent. The
    person holds the first pose until the run's first state (the robot is ready), then
    walks."""

    def __init__(
        self,
        endpoint: str,
        poses: np.ndarray,
        quiet_after_s: float = math.inf,
        robot: str = ROBOT,
    ):
        super().__init__(daemon=True)
        self.robot = robot
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.contract = Contract()
        self.poses = poses
        self.quiet_after_s = quiet_after_s
        self.good: list[list[float]] = []  # the 6-D poses of the messages a tracker accepts
        self.bad = {"wrong_frame": 0, "jump": 0, "non_finite": 0}
        self.last_good_s = 0.0
        self.stop = threading.Event()
        self.going = threading.Event()
        self._state = self.session.declare_subscriber(keys.state(robot), lambda _: self.going.set())
        self._rng = np.random.default_rng(3)

    def message(self, pose: np.ndarray, frame: str = "world") -> bytes:
        return self.contract.encode(
            "handle_pose",
            {
                "robot": self.robot,
                "stamp_us": now_us(),
                "frame": frame,
                "position": [float(v) for v in pose[:3]],
                "orientation": quaternion(*(float(v) for v in pose[3:])),
            },
        )

    def run(self) -> None:
        publisher = zenoh_config.control_publisher(self.session, keys.handle(self.robot))
        walked_from = math.inf
        for n in range(10**6):
            now = time.monotonic()
            if self.stop.is_set() or now - walked_from > self.quiet_after_s:
                break
            if self.going.is_set():
                walked_from = min(walked_from, now)
            index = min(int(max(now - walked_from, 0.0) / 0.1), len(self.poses) - 1)
            pose = self.poses[index] + np.r_[self._rng.normal(0, 0.002, 3), 0, 0, 0]
            if n % 10 == 5:
                publisher.put(self.message(pose, frame="camera"))
                self.bad["wrong_frame"] += 1
            elif n % 17 == 8:  # a reflection half a metre off
                publisher.put(self.message(pose + np.r_[0.5, 0, 0, 0, 0, 0]))
                self.bad["jump"] += 1
            elif n == 30:  # JSON has no NaN: the contract refuses it before the tracker
                text = self.message(pose).decode().replace('"position":[', '"position":[NaN,', 1)
                publisher.put(text.encode())
                self.bad["non_finite"] += 1
            else:
                publisher.put(self.message(pose))
                self.good.append(pose.tolist())
                self.last_good_s = time.monotonic()
            time.sleep(1.0 / PUBLISH_HZ)
        publisher.undeclare()

    def close(self) -> None:
        self.stop.set()
        self.join(5.0)
        self._state.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with local_stack(tmp_path_factory.mktemp("tracked"), workers=1) as stack:
        yield stack


@pytest.fixture
def planner(stack: Stack) -> Iterator[Planner]:
    planner = Planner(stack.endpoint)
    assert planner.pool.wait_for(1, 30.0)
    yield planner
    planner.close()


def walk() -> np.ndarray:
    """The slalom's first poses from the carry pose: where the person leads the handle."""
    return RunSpec(trajectory="slalom", n_points=N_POINTS + 40).nominal(KIN)


TRACKED: dict[str, Any] = {"human": "tracked", "reference": "predicted", "trajectory": "slalom"}


def test_the_sim_follows_a_tracked_person(stack: Stack, planner: Planner, tmp_path: Path) -> None:
    walker = Walker(stack.endpoint, walk())
    recorder = SessionRecorder(planner.session, f"cotransport/{ROBOT}/**", tmp_path / "run.mcap")
    walker.start()
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        # in real time: the person walks at the slalom's 0.18 m/s whatever the planner does
        result = planner.run(robot=ROBOT, n_points=N_POINTS, clock="realtime", **TRACKED)
    finally:
        walker.close()
        recorder.close()
    assert result.steps == N_POINTS - 1
    # Every human observation is one of the poses a tracker accepts, unchanged.
    observed = np.array(recorded_human(tmp_path / "run.mcap"))
    assert observed.shape == (N_POINTS, 6)
    good = np.array(walker.good)
    distance = np.linalg.norm(good[None, :, :3] - observed[:, None, :3], axis=2)
    nearest = np.argmin(distance, axis=1)
    assert np.max(distance[np.arange(N_POINTS), nearest]) < 1e-12
    # through a quaternion and back: equal to rounding
    np.testing.assert_allclose(observed[:, 3:], good[nearest, 3:], atol=1e-9)
    # the person walked 4 s of the slalom (0.5 m as the crow flies), and the gripper followed
    assert np.linalg.norm(observed[-1, :2] - observed[0, :2]) > 0.3
    ee = np.array(
        [
            m.json()["ee_pose"][0][:3]
            for m in read_messages(tmp_path / "run.mcap")
            if m.topic == keys.state(ROBOT) and m.message_encoding == "json"
        ][:N_POINTS]
    )
    error = np.linalg.norm(ee - observed[:, :3], axis=1)
    rms = float(np.sqrt(np.mean(error[1:] ** 2)))
    print(f"tracked person in the sim: EE RMS {rms:.4f} m, max {error.max():.4f} m")
    assert rms < 0.1
    assert all(walker.bad.values())
    log = (stack.log_dir / "sim.log").read_text()
    assert "handle pose refused: wrong frame" in log
    assert "handle pose refused: jump: moved 0.5" in log or "jump 1" in log
    assert "handle_pose" in log  # the NaN, refused by the contract


def test_a_tracker_that_goes_quiet_halts_the_run(stack: Stack, planner: Planner) -> None:
    walker = Walker(stack.endpoint, walk(), quiet_after_s=2.0)
    walker.start()
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        # in real time (a person walks at their pace): 20 s, longer than the 2 s walk
        with pytest.raises(RunError, match=r"halted the run: tracker: no handle pose for 0\.3"):
            planner.run(robot=ROBOT, n_points=200, clock="realtime", **TRACKED)
    finally:
        walker.close()


def test_no_tracker_no_tracked_run(stack: Stack, planner: Planner) -> None:
    with pytest.raises(RunError, match="no handle tracker for robot nobody"):
        planner.run(robot="nobody", n_points=N_POINTS, **TRACKED)


def test_a_handle_far_from_the_gripper_is_refused(stack: Stack, planner: Planner) -> None:
    far = walk() + np.r_[0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
    walker = Walker(stack.endpoint, far)
    walker.start()
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        # 0.3 m off, give or take the tracker's 2 mm of noise
        with pytest.raises(RunError, match=r"the tracked handle is 0\.(29|30)\d m .* the gripper"):
            planner.run(robot=ROBOT, n_points=N_POINTS, **TRACKED)
    finally:
        walker.close()


def test_a_recording_replays_as_its_path(stack: Stack, planner: Planner, tmp_path: Path) -> None:
    """The MCAP recording of a tracked run, replayed as the human (``--human run.mcap``),
    gives the C_total of the same poses given as a trajectory file (``--trajectory
    walk.csv``) with a human that follows it exactly (q = 0, and the planner's Σ that of
    q = 0.4, given as Sigma)."""
    walker = Walker(stack.endpoint, walk())
    recorder = SessionRecorder(planner.session, f"cotransport/{ROBOT}/**", tmp_path / "run.mcap")
    walker.start()
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        planner.run(robot=ROBOT, n_points=N_POINTS, **TRACKED)
    finally:
        walker.close()
        recorder.close()
    recording = read_recording(str(tmp_path / "run.mcap"))  # what --human FILE.mcap reads
    csv = tmp_path / "walk.csv"
    lines = [",".join(PATH_COLUMNS)]
    lines += [",".join(repr(v) for v in [0.1 * t, *pose]) for t, pose in enumerate(recording)]
    csv.write_text("\n".join(lines) + "\n")
    path = read_path_csv(csv)  # what --trajectory FILE.csv reads
    sigma = sigma_from_q(0.4, "std").tolist()
    common: dict[str, Any] = {"path": path, "reference": "predicted", "n_points": N_POINTS}
    replayed = planner.run(
        robot="replay0", human="recorded", human_recording=recording, q=0.4, **common
    )
    as_path = planner.run(robot="replay0", q=0.0, Sigma=sigma, **common)
    print(f"C_total replayed {replayed.cost_total!r}, as the path {as_path.cost_total!r}")
    assert replayed.cost_total == as_path.cost_total
    assert replayed.steps == as_path.steps == N_POINTS - 1


def test_a_forged_halt_stops_nothing(stack: Stack, planner: Planner) -> None:
    """A state that says ``halt`` counts only signed by the run's robot side: an impostor's,
    for the run's next step, is dropped and the run goes on."""
    contract, forged = Contract(), list[int]()
    publisher = zenoh_config.control_publisher(planner.session, keys.state("forged0"))

    def forge(sample: zenoh.Sample) -> None:
        head = contract.decode_frame("robot_state", sample.payload.to_bytes()).header
        if "halt" in head or len(forged) > 50:
            return
        fake = {k: head[k] for k in ("robot", "run_id", "lanes")}
        fake |= {"step": head["step"] + 1, "stamp_us": now_us(), "halt": "impostor"}
        arrays = [("base_xy", np.zeros((1, 2))), ("theta", np.zeros((1, 8))),
                  ("ee_pose", np.zeros((1, 6))), ("u_executed", np.zeros((1, 9)))]  # fmt: skip
        payload = contract.encode_frame("robot_state", fake, arrays)
        publisher.put(payload, attachment=bytes(16))
        forged.append(fake["step"])

    subscriber = planner.session.declare_subscriber(keys.state("forged0"), forge)
    try:
        result = planner.run(robot="forged0", n_points=N_POINTS, trajectory="slalom")
    finally:
        subscriber.undeclare()
        publisher.undeclare()
    assert len(forged) > 10
    assert result.steps == N_POINTS - 1


DRIVE_HANDLE = Path(__file__).resolve().parents[2] / "scripts" / "drive_handle.py"


def test_the_shipped_script_walks_a_person_for_the_sim(stack: Stack, planner: Planner) -> None:
    """``scripts/drive_handle.py --walk``: a real process the sim's tracked run follows."""
    heard = threading.Event()
    subscriber = planner.session.declare_subscriber(keys.handle("walker0"), lambda _: heard.set())
    script = subprocess.Popen(
        [sys.executable, str(DRIVE_HANDLE), "--walk", "slalom", "--robot", "walker0",
         "--connect", stack.endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        assert heard.wait(60), "the script never published the handle"
        result = planner.run(robot="walker0", n_points=20, clock="realtime", **TRACKED)
    finally:
        subscriber.undeclare()
        script.terminate()
        script.wait(10)
    assert result.steps == 19


def test_the_shipped_script_moves_the_handle_with_the_keys(stack: Stack, planner: Planner) -> None:
    """``scripts/drive_handle.py`` in a terminal (a pty): holding 'd' moves the handle to the
    right (−y) at its speed; 'x' quits."""
    seen: list[dict[str, Any]] = []
    contract = Contract()
    subscriber = planner.session.declare_subscriber(
        keys.handle("keys0"),
        lambda s: seen.append(contract.decode("handle_pose", s.payload.to_bytes())),
    )
    leader, follower = pty.openpty()
    script = subprocess.Popen(
        [sys.executable, str(DRIVE_HANDLE), "--robot", "keys0", "--speed", "0.2",
         "--connect", stack.endpoint],
        stdin=follower, stdout=follower, stderr=follower,
    )  # fmt: skip
    os.close(follower)
    try:
        assert wait_until(lambda: len(seen) > 10, 20.0)
        before = np.array(seen[-1]["position"])
        pressed = time.monotonic()
        for _ in range(20):  # a held key, repeated every 50 ms for 1 s
            os.write(leader, b"d")
            time.sleep(0.05)
        held_s = time.monotonic() - pressed
        # the key's hold ends: the handle stops (its last 10 poses, 0.2 s, are one)
        assert wait_until(lambda: len({tuple(m["position"]) for m in seen[-10:]}) == 1, 20.0)
        after = np.array(seen[-1]["position"])
        os.write(leader, b"x")
        assert script.wait(10) == 0
    finally:
        script.kill()
        subscriber.undeclare()
        os.close(leader)
    moved = after - before
    print(f"'d' held for {held_s:.2f} s: the handle moved {np.round(moved, 3).tolist()} m")
    # 0.2 m/s while held, and up to the script's 0.6 s hold after the last key (its reads
    # may lag the writes by a publishing period or a moment's load: 0.3 s)
    assert 0.2 * (held_s - 0.3) < -moved[1] < 0.2 * (held_s + 0.6 + 0.3)
    assert abs(moved[0]) < 1e-9
    assert abs(moved[2]) < 1e-9


def test_a_flood_of_robot_names_does_not_lock_a_person_out(stack: Stack, planner: Planner) -> None:
    """One pose for each of 64 made-up robots fills the sim's table of trackers; they go
    quiet, and a real person's robot still gets one (a stale tracker makes room)."""
    walker = Walker(stack.endpoint, walk(), robot="victim0")
    for i in range(64):
        fake = walker.message(walk()[0]).replace(b"victim0", f"junk{i}".encode())
        walker.session.put(keys.handle(f"junk{i}"), fake)
    time.sleep(0.5)  # stale: older than 0.3 s
    walker.start()
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        result = planner.run(robot="victim0", n_points=10, **TRACKED)
    finally:
        walker.close()
    assert result.steps == 9


class Intruder(threading.Thread):
    """Another session on the handle key, one second into the walk: ``count`` poses
    ``every_s`` apart, each ``step_m`` further along x from the person's latest pose,
    stamped ``stamp_us`` (None: now)."""

    def __init__(
        self,
        endpoint: str,
        walker: Walker,
        count: int,
        every_s: float,
        step_m: float,
        stamp_us: int | None,
    ) -> None:
        super().__init__(daemon=True)
        self.walker, self.count, self.every_s = walker, count, every_s
        self.step_m, self.stamp_us = step_m, stamp_us
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.sent = 0

    def run(self) -> None:
        publisher = zenoh_config.control_publisher(self.session, keys.handle(self.walker.robot))
        self.walker.going.wait(60.0)
        time.sleep(1.0)  # the run is live, the person walking
        start = np.array(self.walker.good[-1])
        for i in range(1, self.count + 1):
            message = json.loads(self.walker.message(start + np.r_[self.step_m * i, 0, 0, 0, 0, 0]))
            if self.stamp_us is not None:
                message["stamp_us"] = self.stamp_us
            publisher.put(json.dumps(message).encode())
            self.sent += 1
            time.sleep(self.every_s)
        publisher.undeclare()

    def close(self) -> None:
        self.join(10.0)
        self.session.close()


def step_speeds(path: Path) -> np.ndarray:
    """How fast the recorded human moved from each step to the next (m/s)."""
    observed = np.array(recorded_human(path))
    return np.linalg.norm(np.diff(observed[:, :3], axis=0), axis=1) / 0.1


def intruded_run(
    stack: Stack, planner: Planner, robot: str, recording: Path, **attack: Any
) -> tuple[Intruder, str]:
    """A tracked realtime run on ``robot`` while an :class:`Intruder` puts poses; how it
    ended ("": at its last step, or the halt's reason)."""
    walker = Walker(stack.endpoint, walk(), robot=robot)
    intruder = Intruder(stack.endpoint, walker, **attack)
    recorder = SessionRecorder(planner.session, f"cotransport/{robot}/**", recording)
    walker.start()
    intruder.start()
    ended = ""
    try:
        assert wait_until(lambda: len(walker.good) > 5)
        result = planner.run(robot=robot, n_points=N_POINTS, clock="realtime", **TRACKED)
        assert result.steps == N_POINTS - 1
    except RunError as exc:
        ended = str(exc)
    finally:
        intruder.close()
        walker.close()
        recorder.close()
    assert intruder.sent == attack["count"]
    return intruder, ended


def test_poses_within_the_noise_do_not_add_up_to_a_sprint(
    stack: Stack, planner: Planner, tmp_path: Path
) -> None:
    """1,001 poses 1 ms apart, each 1.9 cm on (inside the 2 cm noise allowance of a pose:
    19 m/s): the allowance is granted once over the tracker's window, so the simulated
    person moves at a person's speed at most; their own poses may then be too far from
    where they were dragged, and the run halts (the robot stops), never faster."""
    attack = {"count": 1001, "every_s": 0.001, "step_m": 0.019, "stamp_us": None}
    _, ended = intruded_run(stack, planner, "sprint0", tmp_path / "run.mcap", **attack)
    speeds = step_speeds(tmp_path / "run.mcap")
    print(f"the simulated person's fastest step: {speeds.max():.2f} m/s; {ended or 'finished'}")
    assert len(speeds) >= 10  # the attack came while the run was live
    assert speeds.max() <= 3.0 + 0.02 / 0.1  # a person's speed, and the noise once
    assert not ended or "halted the run: tracker" in ended


def test_a_pose_stamped_in_2255_does_not_lock_the_person_out(
    stack: Stack, planner: Planner, tmp_path: Path
) -> None:
    """One pose at the person's place stamped 2**53 - 1 µs is refused (far ahead of their
    tracker's clock), and the person's own poses go on being taken: the run ends at its
    last step."""
    attack = {"count": 1, "every_s": 0.0, "step_m": 0.0, "stamp_us": 2**53 - 1}
    _, ended = intruded_run(stack, planner, "stamp0", tmp_path / "run.mcap", **attack)
    assert ended == ""
