"""The bridge process against a real ROS master and the fake Fetch: start-up, safety, e-stop.

Each test starts rosmaster, the fake Fetch (at the carry posture), a Zenoh router and the
bridge process (``python -m cotransport.services.fetch_bridge``), drives the bridge over
Zenoh like the planner would, and watches what reaches the robot with ``fetch_probe.py
listen`` (every /cmd_vel Twist and every arm goal, stamped on arrival).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cotransport.apps.stack import local_stack
from cotransport.numerics.kinematics import CARRY_POSTURE, DEFAULT_TORSO_HEIGHT_M, FetchKinematics

from .bridge_helpers import BRIDGE_MODULE, ROBOT, Wire
from .conftest import (
    BridgeStack,
    BridgeStarter,
    clean_env,
    require_ros,
    ros_client_env,
    running_graph,
)

U_MAX = FetchKinematics().limits.u_max
CARRY_ARM = np.array(CARRY_POSTURE[1:])
#: How late a stop may be seen across processes in these tests (s): room for a loaded
#: machine's delivery and scheduling (tens of ms on a quiet one), still far below a stalled
#: watchdog's seconds.
LATENCY_S = 0.3


def run_bridge(*args: str, env: dict[str, str], timeout_s: float = 60.0) -> Any:
    """The bridge process run to its end (start-up checks); its CompletedProcess."""
    return subprocess.run(
        [sys.executable, "-m", BRIDGE_MODULE, "--robot", ROBOT, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


@pytest.fixture
def wire_of() -> Iterator[Any]:
    wires: list[Wire] = []

    def connect(bridge: BridgeStack) -> Wire:
        wires.append(Wire(bridge.endpoint))
        return wires[-1]

    yield connect
    for wire in wires:
        wire.close()


def nonzero(twists: list[list[float]]) -> list[list[float]]:
    return [t for t in twists if t[1] != 0.0 or t[2] != 0.0]


# ---------------------------------------------------------------------- start-up


def test_missing_ros_install_fails_clearly(tmp_path: Path) -> None:
    done = run_bridge(env={**os.environ, "COTRANSPORT_ROS_DIST_PACKAGES": str(tmp_path)})
    assert done.returncode == 2, done.stderr
    assert "ROS 1 is not installed" in done.stderr
    assert "apt-get install" in done.stderr
    assert "python3-rospy" in done.stderr


def test_no_master_fails_clearly(ros_gen_dir: Path, tmp_path: Path) -> None:
    env = clean_env(
        ROS_MASTER_URI="http://127.0.0.1:9/",  # the discard port: nobody answers
        ROS_HOME=str(tmp_path),
        ROS_LOG_DIR=str(tmp_path),
    )
    env["PATH"] = os.environ.get("PATH", "")
    done = run_bridge("--ros-gen", str(ros_gen_dir), env=env)
    assert done.returncode == 3, done.stderr
    assert "no ROS master at ROS_MASTER_URI=http://127.0.0.1:9/" in done.stderr


def test_control_msgs_are_generated_on_first_start(tmp_path: Path) -> None:
    require_ros()
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    first = run_bridge("--check-ros", env=env)
    assert first.returncode == 0, first.stderr
    assert "control_msgs generated into" in first.stdout
    (cached,) = (tmp_path / "cache" / "cotransport").iterdir()
    assert (cached / "control_msgs" / "msg" / "_FollowJointTrajectoryGoal.py").is_file()
    second = run_bridge("--check-ros", env=env)
    assert second.returncode == 0, second.stderr
    assert f"control_msgs found in {cached}" in second.stdout


def test_control_msgs_with_other_md5_sums_are_refused(ros_gen_dir: Path, tmp_path: Path) -> None:
    tampered = tmp_path / "ros_gen"
    shutil.copytree(ros_gen_dir, tampered)
    module = tampered / "control_msgs" / "msg" / "_JointTolerance.py"
    text = module.read_text()
    assert "f544fe9c16cf04547e135dd6063ff5be" in text
    module.write_text(text.replace("f544fe9c16cf04547e135dd6063ff5be", "0" * 32))
    done = run_bridge("--check-ros", "--ros-gen", str(tampered), env=dict(os.environ))
    assert done.returncode == 2
    assert "differ from ROS noetic's" in done.stderr


def test_ros_layer_refuses_non_finite_numbers(ros_gen_dir: Path) -> None:
    script = f"""
import math
from cotransport.services.fetch_bridge import ros_env
from pathlib import Path
ros_env.prepare(ros_gen=Path({str(ros_gen_dir)!r}))
from cotransport.services.fetch_bridge.ros_robot import _finite
from cotransport.services.fetch_bridge.safety import CommandRefusedError
for bad in (math.nan, math.inf, -math.inf):
    try:
        _finite([0.0, bad], "test")
    except CommandRefusedError:
        continue
    raise SystemExit(f"{{bad}} passed")
print("refused")
"""
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "refused"


# ---------------------------------------------------------------------- through ROS


def test_commands_are_clipped_scaled_and_refused(start_bridge: BridgeStarter, wire_of: Any) -> None:
    bridge = start_bridge("--speed-scale", "0.5")
    wire = wire_of(bridge)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    assert wire.wait_state(run_id, 0) is not None
    probe = bridge.graph.start_probe("listen", "--duration-s", "1.5")
    probe.wait_ready()
    # What the decoder refuses never reaches the robot.
    valid = {"robot": ROBOT, "run_id": run_id, "step": 0, "stamp_us": 1, "u": [0.1] * 9}
    text = json.dumps(valid)
    for token in ("NaN", "Infinity", "1e999"):
        wire.raw_command(text.replace("0.1]", f"{token}]").encode())
    bridge.wait_log("bad command message", count=3)
    wire.command(run_id, 0, [3.0, -10.0, 5.0, 0.0, 0.0, 0.2, 0.0, 0.0, -9.0])
    state = wire.wait_state(run_id, 1)
    report = probe.report()

    scaled = 0.5 * U_MAX
    expected = [scaled[0], -scaled[1], scaled[2], 0.0, 0.0, 0.2, 0.0, 0.0, -scaled[8]]
    assert state is not None
    assert state["u_executed"] == pytest.approx(expected)
    (twist,) = nonzero(report["cmd_vel"])
    assert twist[1:] == pytest.approx(expected[:2])
    goal, *_ = report["goals"]
    (point,) = goal["points"]
    assert goal["stamp"] == 0.0  # start on arrival: no clock sync with the robot needed
    assert point["t_s"] == pytest.approx(0.1)
    assert point["velocities"] == pytest.approx(expected[2:])
    assert point["positions"] == pytest.approx(CARRY_ARM + 0.1 * np.array(expected[2:]), abs=1e-3)
    # The arm reached it: state 1 is measured, and the fake follows its limits.
    assert state["theta"][1:] == pytest.approx(point["positions"], abs=0.02)
    log = bridge.log()
    assert log.count("bad command message") == 3
    assert "command clipped to the limits" in log
    assert "v +3 -> +0.5" in log


@pytest.mark.parametrize("watchdog_s", [0.25, 0.6])
def test_watchdog_stops_the_base_and_holds_the_arm(
    start_bridge: BridgeStarter, wire_of: Any, watchdog_s: float
) -> None:
    bridge = start_bridge("--watchdog-s", str(watchdog_s))
    wire = wire_of(bridge)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    probe = bridge.graph.start_probe("listen", "--duration-s", str(watchdog_s + 1.0))
    probe.wait_ready()
    sent = wire.command(run_id, 0, [0.3, 0.2, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert wire.wait_state(run_id, 1) is not None
    report = probe.report()  # the planner fell silent after one command

    twists = report["cmd_vel"]
    assert [t[1:] for t in twists] == [[0.3, 0.2], [0.0, 0.0]]
    silence_s = twists[1][0] - twists[0][0]
    print(f"--watchdog-s {watchdog_s}: zero Twist {silence_s:.3f} s after the command's")
    # Never early: the zero Twist left at least watchdog_s after the command was sent. (The
    # gap between the two arrivals can be a little shorter, if the first was delivered late.)
    assert twists[1][0] - sent >= watchdog_s
    assert silence_s <= watchdog_s + LATENCY_S
    command, hold = report["goals"]
    assert command["points"][0]["velocities"][0] == pytest.approx(0.4)
    (held,) = hold["points"]
    assert held["velocities"] == [0.0] * 7
    assert abs(hold["t"] - twists[1][0]) < LATENCY_S
    # Held where the arm was: the last /joint_states before the hold went out.
    arm_then = [j[1:] for j in report["joints"] if j[0] <= hold["t"]][-1]
    assert held["positions"] == pytest.approx(arm_then, abs=2e-3)
    assert held["positions"][0] == pytest.approx(CARRY_ARM[0] + 0.04, abs=5e-3)
    # The base brakes to rest after the zero Twist.
    assert f"watchdog: no valid command for {watchdog_s:.2f}" in bridge.log()


def test_estop_latches_until_released(start_bridge: BridgeStarter, wire_of: Any) -> None:
    bridge = start_bridge()
    wire = wire_of(bridge)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    probe = bridge.graph.start_probe("listen", "--duration-s", "3.5")
    probe.wait_ready()
    u = [0.2, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    wire.command(run_id, 0, u)
    assert wire.wait_state(run_id, 1) is not None

    engaged_ns = time.time_ns()
    t_engage = wire.estop(True, engaged_ns, reason="operator pressed it")
    bridge.wait_log("E-STOP engaged by anyone")
    wire.command(run_id, 1, u)  # refused: no state 2
    bridge.wait_log("command refused, e-stop engaged")
    wire.estop(False, engaged_ns - 1_000_000_000)  # a stale release changes nothing
    bridge.wait_log("release by anyone ignored")
    wire.command(run_id, 1, u)
    bridge.wait_log("command refused, e-stop engaged", count=2)
    assert (run_id, 2) not in wire.states
    t_release = wire.estop(False)
    bridge.wait_log("e-stop released")
    wire.command(run_id, 1, u)
    state = wire.wait_state(run_id, 2)
    report = probe.report()

    assert state is not None
    twists = report["cmd_vel"]
    stop = next(t for t in twists if t[0] >= t_engage)
    assert stop[1:] == [0.0, 0.0]
    assert stop[0] - t_engage < LATENCY_S  # stopped at once, not by a watchdog
    assert any(
        t_engage <= g["t"] < t_engage + LATENCY_S and g["points"][0]["velocities"] == [0.0] * 7
        for g in report["goals"]
    ), "no hold goal at the e-stop"
    moving = nonzero(twists)
    assert not [t for t in moving if t_engage <= t[0] <= t_release], "moved while engaged"
    assert len([t for t in moving if t[0] > t_release]) == 1  # the released command ran
    log = bridge.log()
    assert "E-STOP engaged by anyone (operator pressed it)" in log
    assert log.count("command refused, e-stop engaged") == 2
    assert "release by anyone ignored: stamped before the engagement arrived" in log
    assert "e-stop released" in log


def test_estop_from_the_console_follows_its_operator(
    start_bridge: BridgeStarter, wire_of: Any, tmp_path: Path
) -> None:
    """``cotransport estop`` against the bridge process given operator keys: alice's e-stop
    is not released by bob, nor by an unsigned message, and is by alice."""
    key_file = tmp_path / "operators.json"
    key_file.write_text(json.dumps({"alice": os.urandom(32).hex(), "bob": os.urandom(32).hex()}))
    bridge = start_bridge("--estop-keys", str(key_file))
    wire = wire_of(bridge)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    u = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def console(action: str, *who: str) -> None:
        done = subprocess.run(
            [sys.executable, "-m", "cotransport.apps.cli", "estop", action, "--robot", ROBOT,
             "--connect", bridge.endpoint, "--estop-keys", str(key_file), *who],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr

    console("engage", "--as", "alice")
    bridge.wait_log("E-STOP engaged by alice")
    refusals = {("--as", "bob"): "release by bob ignored", (): "release by anyone ignored"}
    for n, (who, refusal) in enumerate(refusals.items(), start=1):
        console("release", *who)
        bridge.wait_log(refusal)
        wire.command(run_id, 0, u)
        bridge.wait_log("command refused, e-stop engaged", count=n)
        assert (run_id, 1) not in wire.states, who
    console("release", "--as", "alice")
    bridge.wait_log("e-stop released by alice")
    wire.command(run_id, 0, u)
    assert wire.wait_state(run_id, 1) is not None
    log = bridge.log()
    assert "released by its operator only (alice, bob)" in log
    assert "E-STOP engaged by alice" in log
    assert "release by bob ignored: engaged by alice: only they release it" in log
    assert "release by anyone ignored: not signed by an operator" in log
    assert "e-stop released by alice" in log


def test_sigterm_stops_the_robot(start_bridge: BridgeStarter, wire_of: Any) -> None:
    bridge = start_bridge("--watchdog-s", "5")  # the watchdog is not what stops it here
    wire = wire_of(bridge)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    probe = bridge.graph.start_probe("listen", "--duration-s", "1.5")
    probe.wait_ready()
    wire.command(run_id, 0, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert wire.wait_state(run_id, 1) is not None
    t_term = time.time()
    bridge.stack.processes["bridge"].terminate()
    assert bridge.stack.processes["bridge"].wait(10) == 0
    report = probe.report()
    moved, stopped = report["cmd_vel"]
    assert moved[1:] == [0.3, 0.0]
    assert stopped[1:] == [0.0, 0.0]
    assert t_term <= stopped[0] < t_term + 1.0
    (_, hold) = report["goals"]
    assert hold["points"][0]["velocities"] == [0.0] * 7
    assert "stopped (bridge shutting down)" in bridge.log()


def test_a_second_bridge_takes_over(start_bridge: BridgeStarter, wire_of: Any) -> None:
    """ROS allows one node of a name: the newer bridge drives, the older one exits."""
    bridge = start_bridge()
    wire = wire_of(bridge)
    _, reply = wire.setup()
    assert reply["ok"], reply
    bridge.expected_status = 3  # shut down by ROS, not by us
    bridge.stack.start(
        "bridge2", BRIDGE_MODULE, "--robot", ROBOT, "--ros-gen", str(bridge.graph.env["PYTHONPATH"])
    )
    first = bridge.stack.processes["bridge"]
    assert first.wait(30) == 3
    assert "ROS shut this node down" in bridge.log()
    assert "new node registered with same name" in bridge.log()
    run_id, reply = wire.setup()  # the second one answers now
    assert reply["ok"], reply
    assert wire.wait_state(run_id, 0) is not None


def test_go_to_carry_brings_the_arm_to_the_carry_posture(
    ros_gen_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From the fake's all-zero arm: refused at first, served once the arm got there."""
    torso = (f"_torso_lift_m:={DEFAULT_TORSO_HEIGHT_M}",)
    with running_graph(tmp_path, ros_gen_dir, torso) as graph:
        for name, value in ros_client_env(graph).items():
            monkeypatch.setenv(name, value)
        with local_stack(tmp_path / "stack", workers=0, services=()) as stack:
            bridge = ["--robot", ROBOT, "--ros-gen", str(ros_gen_dir)]
            stack.start("bridge", BRIDGE_MODULE, *bridge)
            wire = Wire(stack.endpoint)
            try:
                _, reply = wire.setup()
                assert not reply["ok"]
                assert "not at the carry posture" in reply["error"]
                stack.kill("bridge", signal.SIGTERM)
                stack.start("bridge", BRIDGE_MODULE, *bridge, "--go-to-carry")
                started = time.monotonic()
                run_id, reply = wire.setup()  # answered once the arm is there
                elapsed_s = time.monotonic() - started
                assert reply["ok"], reply
                state = wire.wait_state(run_id, 0)
            finally:
                wire.close()
            log = (stack.log_dir / "bridge.log").read_text()
        assert stack.processes["bridge"].returncode == 0
    assert state is not None
    assert state["theta"] == pytest.approx(CARRY_POSTURE, abs=0.05)
    # 1.6 rad of elbow at 0.3 rad/s: no faster than that.
    assert elapsed_s > 1.6 / 0.3
    assert "arm to" in log


def test_a_signal_on_the_way_to_the_carry_posture_holds_the_arm(
    ros_gen_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM while --go-to-carry moves the arm (at a tenth of its speed: 53 s of elbow
    from the fake's zeros, the bridge still starting): the arm is held where it is and the
    base stopped before the bridge exits, with status 0."""
    torso = (f"_torso_lift_m:={DEFAULT_TORSO_HEIGHT_M}",)
    with running_graph(tmp_path, ros_gen_dir, torso) as graph:
        for name, value in ros_client_env(graph).items():
            monkeypatch.setenv(name, value)
        with local_stack(tmp_path / "stack", workers=0, services=()) as stack:
            bridge = ["--robot", ROBOT, "--ros-gen", str(ros_gen_dir), "--speed-scale", "0.1"]
            stack.start("bridge", BRIDGE_MODULE, *bridge, "--go-to-carry")
            probe = graph.start_probe("listen", "--duration-s", "60", "--until-file", str(
                tmp_path / "seen"))  # fmt: skip
            probe.wait_ready()  # the bridge's publishers are up
            log = stack.log_dir / "bridge.log"
            deadline = time.monotonic() + 60
            while "arm to" not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert "arm to" in log.read_text()
            assert "fetch bridge ready" not in log.read_text()  # still on its way
            stack.kill("bridge", signal.SIGTERM)
            assert stack.processes["bridge"].returncode == 0
            text = log.read_text()
        (tmp_path / "seen").touch()
        report = probe.report()
    hold = report["goals"][-1]
    assert hold["points"][0]["velocities"] == [0.0] * 7
    assert report["cmd_vel"][-1][1:] == [0.0, 0.0]
    assert "fetch bridge: stopped before starting" in text
    assert "stopped (bridge shutting down)" in text
