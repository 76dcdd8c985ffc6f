"""The handle tracker: rigid transforms against an independent construction, the calibration
recovered from its own equations, and every refusal a tracker's mistake must meet."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cotransport.errors import ParameterError
from cotransport.runtime.tracking import (
    Calibration,
    HandleLostError,
    HandleTracker,
    TrackerLimits,
    matrix_of_pose,
    pose_matrix,
    pose_of_matrix,
)
from cotransport.spec import RunSpec

RNG = np.random.default_rng(11)


def random_rigid() -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=RNG.integers(1 << 30)).as_matrix()
    out[:3, 3] = RNG.uniform(-2, 2, 3)
    return out


def test_poses_and_quaternions_agree_with_scipy() -> None:
    for _ in range(50):
        pose = np.r_[
            RNG.uniform(-2, 2, 3), RNG.uniform(-3, 3), RNG.uniform(-1.4, 1.4), RNG.uniform(-3, 3)
        ]
        expected = Rotation.from_euler("ZYX", pose[[5, 4, 3]]).as_matrix()  # Rz·Ry·Rx
        np.testing.assert_allclose(matrix_of_pose(pose)[:3, :3], expected, atol=1e-12)
        np.testing.assert_allclose(pose_of_matrix(matrix_of_pose(pose)), pose, atol=1e-9)
        q = Rotation.from_matrix(expected).as_quat()  # x, y, z, w
        np.testing.assert_allclose(pose_matrix(pose[:3], q), matrix_of_pose(pose), atol=1e-12)


def test_calibration_is_recovered_from_one_correspondence() -> None:
    """Touching: the gripper s is the tracked body h, so T = s·h⁻¹; holding: s = T·h·O."""
    T, O = random_rigid(), random_rigid()  # noqa: E741
    s = random_rigid()
    np.testing.assert_allclose(Calibration.placing_tracker(s, np.linalg.inv(T) @ s), T, atol=1e-12)
    h = np.linalg.inv(T) @ s @ np.linalg.inv(O)
    calibration = Calibration("mocap", T)
    np.testing.assert_allclose(calibration.placing_handle(s, h), O, atol=1e-12)
    np.testing.assert_allclose(Calibration("mocap", T, O).handle_in_odom(h), s, atol=1e-12)


def test_calibration_files(tmp_path: Path) -> None:
    calibration = Calibration("mocap", random_rigid(), random_rigid())
    path = tmp_path / "calibration.json"
    path.write_text(calibration.to_json())
    back = Calibration.load(path)
    assert back.frame == "mocap"
    np.testing.assert_allclose(back.tracker_to_odom, calibration.tracker_to_odom, atol=1e-12)
    np.testing.assert_allclose(back.handle_to_ee, calibration.handle_to_ee, atol=1e-12)
    for text in (
        "not json",
        json.dumps({"frame": "world", "extra": 1}),
        json.dumps({"tracker_to_odom": {"xyz": [0, 0, 0]}}),
        json.dumps({"tracker_to_odom": {"xyz": [0, 0, 0], "quat_xyzw": [0, 0, 0, 2]}}),
        json.dumps({"handle_to_ee": {"xyz": [0, 0, 1e400], "quat_xyzw": [0, 0, 0, 1]}}),
        json.dumps({"frame": ""}),
    ):
        path.write_text(text)
        with pytest.raises(ParameterError):
            Calibration.load(path)
    with pytest.raises(ParameterError):
        Calibration.load(tmp_path / "missing.json")
    with pytest.raises(ParameterError, match="rigid"):
        Calibration("world", np.diag([2.0, 1.0, 1.0, 1.0]))


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


IDENTITY = [0.0, 0.0, 0.0, 1.0]


def test_the_tracker_refuses_what_a_person_cannot_do() -> None:
    clock = Clock()
    tracker = HandleTracker(Calibration("mocap"), TrackerLimits(stale_s=0.3), clock)
    with pytest.raises(HandleLostError, match="no handle pose in frame 'mocap' has come"):
        tracker.handle()
    assert tracker.offer("mocap", [1.0, 0.0, 0.9], IDENTITY) == ""
    clock.now += 0.01
    assert tracker.offer("camera", [1.0, 0.0, 0.9], IDENTITY).startswith("wrong frame")
    assert tracker.offer("mocap", [1.0, math.nan, 0.9], IDENTITY).startswith("non finite")
    assert tracker.offer("mocap", [1.0, 0.0, 0.9], [0.0, 0.0, 0.0, 0.0]).startswith("not unit")
    # 0.1 m in 10 ms is 10 m/s: an outlier; 2 cm is a person (3 m/s) plus the noise allowed
    assert tracker.offer("mocap", [1.1, 0.0, 0.9], IDENTITY).startswith("jump: moved 0.100 m")
    assert tracker.offer("mocap", [1.02, 0.0, 0.9], IDENTITY) == ""
    clock.now += 0.01
    quarter_turn = Rotation.from_euler("z", 90, degrees=True).as_quat()
    assert tracker.offer("mocap", [1.02, 0.0, 0.9], quarter_turn).startswith("jump: turned 1.571")
    # a jump is judged from the last accepted pose, over the time since: after 1 s, 1 m is fine
    clock.now += 0.2
    np.testing.assert_allclose(tracker.handle()[:3, 3], [1.02, 0.0, 0.9])
    clock.now += 0.11
    with pytest.raises(HandleLostError, match=r"no handle pose for 0\.3\d+ s \(limit 0\.3 s\)"):
        tracker.handle()
    clock.now += 0.7
    assert tracker.offer("mocap", [2.0, 0.0, 0.9], IDENTITY) == ""
    counts = {"accepted": 3, "wrong_frame": 1, "non_finite": 1, "not_unit": 1, "jump": 2}
    assert dict(tracker.counts) == counts
    assert tracker.summary() == "accepted 3, jump 2, non_finite 1, not_unit 1, wrong_frame 1"


def test_the_calibration_maps_the_handle_into_the_robots_frame() -> None:
    T, O = random_rigid(), random_rigid()  # noqa: E741
    r = random_rigid()
    h = np.linalg.inv(T) @ r @ np.linalg.inv(O)
    tracker = HandleTracker(Calibration("mocap", T, O))
    quat = Rotation.from_matrix(h[:3, :3]).as_quat()
    assert tracker.offer("mocap", h[:3, 3], quat) == ""
    np.testing.assert_allclose(tracker.handle(), r, atol=1e-12)


def test_a_recorded_human_is_replayed_in_process() -> None:
    """In process as through the sim: human = 'recorded' leads along its poses, read as a
    path is, and equals a human that follows the same path exactly (q = 0)."""
    from cotransport.apps.experiments import run_trials
    from cotransport.numerics.dare import sigma_from_q
    from cotransport.numerics.planning import Variant

    rows = [[0.01 * i, 0.003 * i, 0.0, 0.0, 0.0, 0.002 * i] for i in range(20)]
    sigma = sigma_from_q(0.4, "std").tolist()
    replayed = RunSpec(path=rows, human="recorded", human_recording=rows, algorithms=["PO-HU"])
    as_path = RunSpec(path=rows, q=0.0, Sigma=sigma, algorithms=["PO-HU"])
    costs = [run_trials(s, Variant.PO_HU, [0]).cost_total[0] for s in (replayed, as_path)]
    assert costs[0] == costs[1]
    with pytest.raises(ParameterError, match="tracked"):
        run_trials(
            RunSpec(human="tracked", reference="predicted", algorithms=["PO-HU"]),
            Variant.PO_HU,
            [0],
        )


def test_one_source_speaks_for_the_handle() -> None:
    """A second publisher is a conflict (the handle is lost while it speaks), never a
    takeover; after the bound one is gone for stale_s, another may bind. Stamps advance."""
    clock = Clock()
    tracker = HandleTracker(Calibration("mocap"), TrackerLimits(stale_s=0.3), clock)
    here = [1.0, 0.0, 0.9]
    assert tracker.offer("mocap", here, IDENTITY, "/mocap", 1.0) == ""
    clock.now += 0.01
    assert tracker.offer("mocap", here, IDENTITY, "/mocap", 1.0).startswith("old stamp")
    assert tracker.offer("mocap", here, IDENTITY, "/mocap", 1.01) == ""
    assert tracker.offer("mocap", [1.01, 0.0, 0.9], IDENTITY, "/intruder", 5.0).startswith(
        "other source: '/intruder', bound to '/mocap'"
    )
    with pytest.raises(HandleLostError, match="two sources publish the handle"):
        tracker.handle()
    stamped_at = clock.now  # the mocap's clock: 1.01 then
    for _ in range(40):  # the person goes on; the conflict ends 0.3 s after the intruder
        clock.now += 0.01
        stamp = 1.01 + clock.now - stamped_at
        assert tracker.offer("mocap", here, IDENTITY, "/mocap", stamp) == ""
    np.testing.assert_allclose(tracker.handle()[:3, 3], here)
    clock.now += 0.31  # the mocap is gone: a new node (a restart) binds
    assert tracker.offer("mocap", here, IDENTITY, "/mocap_restarted", 0.5) == ""
    assert tracker.counts["other_source"] == 1
    assert tracker.counts["old_stamp"] == 1


def test_a_bad_recording_or_calibration_is_a_parameter_error(tmp_path: Path) -> None:
    from cotransport.runtime.recording import McapRecorder, recorded_human
    from cotransport.wire.messages import Contract

    path = tmp_path / "odd.mcap"
    recorder = McapRecorder(path, Contract())
    recorder.close()
    with pytest.raises(ParameterError, match="a recording with a cotransport/<robot>/human"):
        recorded_human(path)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap")
    with pytest.raises(ParameterError, match="a readable MCAP recording"):
        recorded_human(tmp_path / "junk.mcap")
    calibration = tmp_path / "calibration.json"
    for entry in (
        {"xyz": ["a", 0, 0], "quat_xyzw": [0, 0, 0, 1]},
        {"xyz": [0, 0, 0], "quat_xyzw": {}},
    ):
        calibration.write_text(json.dumps({"tracker_to_odom": entry}))
        with pytest.raises(ParameterError, match="tracker_to_odom"):
            Calibration.load(calibration)


def test_a_half_turn_survives_the_file(tmp_path: Path) -> None:
    half_turn = np.eye(4)
    half_turn[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]  # 180° about (1, -1, 0)/√2
    path = tmp_path / "calibration.json"
    path.write_text(Calibration("world", half_turn).to_json())
    np.testing.assert_allclose(Calibration.load(path).tracker_to_odom, half_turn, atol=1e-12)


def test_a_recorded_person_may_move_faster_than_the_robot() -> None:
    """A recording is a person's: steps up to 3 m/s (0.32 m a step) replay; beyond, not."""
    rows = [[0.15 * i, 0.0, 0.0, 0.0, 0.0, 0.0] for i in range(10)]
    spec = RunSpec(human="recorded", human_recording=rows, n_points=10)
    assert spec.human_recording == rows
    with pytest.raises(ValueError, match="a person's 3 m/s"):
        RunSpec(human="recorded", human_recording=[[0.4 * i, 0, 0, 0, 0, 0] for i in range(10)])


def test_poses_each_a_little_too_fast_cannot_add_up_to_a_sprint() -> None:
    """1,001 poses 1 ms apart, each 2.1 cm on (21 m/s): the noise allowance is granted once
    over the window, not per pose, and poses come at most every 2 ms."""
    clock = Clock()
    limits = TrackerLimits(stale_s=0.3)
    tracker = HandleTracker(Calibration("mocap"), limits, clock)
    x0, started = 1.0, clock.now
    assert tracker.offer("mocap", [x0, 0.0, 0.9], IDENTITY, "", clock.now) == ""
    for i in range(1, 1001):
        clock.now += 0.001
        tracker.offer("mocap", [x0 + 0.021 * i, 0.0, 0.9], IDENTITY, "", clock.now)
        if tracker.lost():  # stale: its last pose was long ago, nothing is handed out
            continue
        reached = tracker.handle()[:3, 3][0] - x0
        assert reached <= limits.max_speed_mps * (clock.now - started) + limits.noise_m + 1e-9
    assert tracker.counts["jump"] >= 900
    # standing still, 1 ms apart: one pose in two is taken
    still = HandleTracker(Calibration("mocap"), limits, clock)
    for _ in range(1000):
        clock.now += 0.001
        still.offer("mocap", [x0, 0.0, 0.9], IDENTITY, "", clock.now)
    assert still.counts["accepted"] <= 1 + 1.0 / limits.min_interval_s
    assert still.counts["too_fast"] >= 400
    # an honest move at 2 m/s, with 5 mm of noise each way, passes throughout
    honest = HandleTracker(Calibration("mocap"), limits, clock)
    rng = np.random.default_rng(1)
    for i in range(200):
        clock.now += 0.01
        x = 2.0 * 0.01 * i + rng.uniform(-0.005, 0.005)
        assert honest.offer("mocap", [x, 0.0, 0.9], IDENTITY, "", clock.now) == "", i


def test_a_stamp_far_ahead_locks_nobody_out() -> None:
    """A pose stamped 2**53 - 1 µs is refused while the source is bound, and its next poses
    are taken; one taken as the first pose heard holds the source's own poses back for
    stale_s at most. A frozen tracker (the same stamp again) still goes stale."""
    clock = Clock()
    tracker = HandleTracker(Calibration("mocap"), TrackerLimits(stale_s=0.3), clock)
    here, far_s = [1.0, 0.0, 0.9], (2**53 - 1) / 1e6
    for i in range(10):
        clock.now += 0.01
        assert tracker.offer("mocap", here, IDENTITY, "/mocap", 50.0 + 0.01 * i) == ""
    clock.now += 0.005
    assert tracker.offer("mocap", here, IDENTITY, "/mocap", far_s).startswith("far stamp")
    for i in range(10, 100):  # a second of the person's poses: all taken, never lost
        clock.now += 0.01
        assert tracker.offer("mocap", here, IDENTITY, "/mocap", 50.0 + 0.01 * i) == ""
        tracker.handle()
    late = HandleTracker(Calibration("mocap"), TrackerLimits(stale_s=0.3), clock)
    assert late.offer("mocap", here, IDENTITY, "/mocap", far_s) == ""  # the first heard
    taken = []
    for i in range(100):
        clock.now += 0.01
        taken.append(late.offer("mocap", here, IDENTITY, "/mocap", 50.0 + 0.01 * i) == "")
    assert taken.index(True) <= 31  # bound again after 0.3 s
    assert all(taken[taken.index(True) :])
    frozen = HandleTracker(Calibration("mocap"), TrackerLimits(stale_s=0.3), clock)
    assert frozen.offer("mocap", here, IDENTITY, "/mocap", 7.0) == ""
    for _ in range(50):
        clock.now += 0.01
        assert frozen.offer("mocap", here, IDENTITY, "/mocap", 7.0).startswith("old stamp")
    with pytest.raises(HandleLostError, match="no handle pose for"):
        frozen.handle()
