"""Fixtures that run a real ROS 1 graph: Debian's rosmaster and the fake Fetch node.

pytest runs in the project's virtual environment, which has no rospy, so nothing here imports
ROS. Every ROS process (rosmaster, ``fake_fetch.py``, ``fetch_probe.py``) runs under Debian's
``/usr/bin/python3`` with a clean environment; the tests read what the probe prints. That
keeps the tests independent of how the venv was made, and the ROS side on the interpreter
Debian built it for.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import time
import xmlrpc.client
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import pytest

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[1]
BRIDGE_DIR = REPO_ROOT / "services" / "fetch_bridge"
GENERATE_MSGS = BRIDGE_DIR / "generate_msgs.py"
APT_PACKAGES = BRIDGE_DIR / "apt-packages.txt"
FAKE_FETCH = HERE / "fake_fetch.py"
FETCH_PROBE = HERE / "fetch_probe.py"

DEBIAN_PYTHON = Path(os.environ.get("COTRANSPORT_ROS_PYTHON", "/usr/bin/python3"))
ROSMASTER = Path("/usr/bin/rosmaster")
ROS_IMPORTS = (
    "import rospy, actionlib, genpy, genmsg; "
    "import std_msgs.msg, geometry_msgs.msg, sensor_msgs.msg, nav_msgs.msg, "
    "trajectory_msgs.msg, actionlib_msgs.msg"
)
FAKE_FETCH_TOPICS = ("/odom", "/joint_states", "/arm_controller/follow_joint_trajectory/status")
STARTUP_TIMEOUT_S = 20.0

# Variables of the caller's Python or ROS setup that must not leak into Debian's ROS processes.
_LEAKY_ENV_PREFIXES = ("PYTHON", "VIRTUAL_ENV", "ROS_", "CONDA")


def install_hint() -> str:
    """The apt-get command that installs what these tests need."""
    packages = " ".join(APT_PACKAGES.read_text().split())
    return f"apt-get install -y --no-install-recommends {packages}"


def ros_toolchain_problems() -> list[str]:
    """What is missing for the ROS tests; empty when Debian's ROS 1 is usable."""
    if not DEBIAN_PYTHON.is_file():
        return [f"{DEBIAN_PYTHON} (Debian's python3) not found"]
    problems = []
    if not ROSMASTER.is_file():
        problems.append(f"{ROSMASTER} not found (package python3-rosmaster)")
    done = DebianPython().run("-c", ROS_IMPORTS)
    if done.returncode != 0:
        last_line = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        problems.append(f"{DEBIAN_PYTHON} cannot import rospy and the messages: {last_line}")
    return problems


def require_ros() -> None:
    """Fail, never skip, when the ROS 1 toolchain is missing: the bridge needs it."""
    problems = ros_toolchain_problems()
    if problems:
        pytest.fail(
            "Debian's ROS 1 is missing: "
            + "; ".join(problems)
            + f". Install it with: {install_hint()}",
            pytrace=False,
        )


class RosToolchain(NamedTuple):
    """What :func:`ros_toolchain_problems` found, and how to fix it."""

    problems: list[str]
    install_hint: str


class DebianPython:
    """Runs Debian's python3 with a clean environment (no venv or ROS settings leak in)."""

    path = DEBIAN_PYTHON

    def run(self, *args: str, pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
        """Run ``python3 *args``; ``pythonpath`` becomes its PYTHONPATH."""
        extra = {"PYTHONPATH": str(pythonpath)} if pythonpath else {}
        return subprocess.run(
            [str(self.path), *args],
            env=clean_env(**extra),
            capture_output=True,
            text=True,
            check=False,
        )


def clean_env(**ros_vars: str) -> dict[str, str]:
    """This process's environment without Python, venv and ROS settings, plus ``ros_vars``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(_LEAKY_ENV_PREFIXES)}
    env.update(ros_vars)
    return env


def _die_with_parent() -> None:
    """Run in the child before exec: own process group, and SIGTERM if pytest dies.

    The group lets teardown signal a process and anything it spawned; the parent-death
    signal (Linux ``prctl(PR_SET_PDEATHSIG)``) means even a killed pytest leaves no
    rosmaster behind.
    """
    os.setsid()
    # A shell that starts pytest in the background makes it ignore SIGINT, and the child
    # would inherit that; rosmaster then only stops on SIGTERM after the grace period.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    pr_set_pdeathsig = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGINT (ROS's clean shutdown), then SIGTERM, then SIGKILL, to the process group."""
    for sig, grace_s in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        return sock.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class RosGraph:
    """A running ROS graph: its master's URI, the environment for its processes, its logs."""

    master_uri: str
    env: dict[str, str]
    log_dir: Path

    def published_topics(self) -> set[str]:
        """Topics that have at least one publisher, as the master sees them."""
        master = xmlrpc.client.ServerProxy(self.master_uri)
        state: Any = master.getSystemState("/pytest")
        code, _, (publishers, _, _) = state
        return {topic for topic, nodes in publishers if nodes} if code == 1 else set()

    def probe(self, *args: str, timeout_s: float = 60.0) -> dict[str, Any]:
        """Run ``fetch_probe.py`` with ``args`` under Debian's python3; return its JSON report."""
        done = subprocess.run(
            [str(DEBIAN_PYTHON), str(FETCH_PROBE), *args],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        if done.returncode != 0 or not done.stdout.strip():
            pytest.fail(
                f"fetch_probe {' '.join(args)} exited {done.returncode}:\n{done.stderr}",
                pytrace=False,
            )
        report: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
        return report


def _wait_until(ready: Any, procs: list[subprocess.Popen[bytes]], what: str, logs: Path) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        for proc in procs:
            if proc.poll() is not None:
                pytest.fail(f"{what}: a process exited with {proc.returncode}; logs in {logs}")
        try:
            if ready():
                return
        except (OSError, xmlrpc.client.Error):
            pass  # the master is still coming up
        time.sleep(0.05)
    pytest.fail(f"{what}: not ready after {STARTUP_TIMEOUT_S} s; logs in {logs}")


@pytest.fixture(scope="session")
def ros_toolchain() -> RosToolchain:
    """The state of Debian's ROS 1 on this machine."""
    return RosToolchain(ros_toolchain_problems(), install_hint())


@pytest.fixture(scope="session")
def debian_python() -> DebianPython:
    """Runs scripts under Debian's python3, where rospy and genpy live."""
    return DebianPython()


@pytest.fixture(scope="session")
def ros_gen_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """control_msgs classes generated for this session by ``generate_msgs.py``."""
    require_ros()
    out_dir = tmp_path_factory.mktemp("ros_gen")
    done = DebianPython().run(str(GENERATE_MSGS), "--out", str(out_dir))
    if done.returncode != 0:
        pytest.fail(f"generate_msgs.py failed:\n{done.stdout}{done.stderr}", pytrace=False)
    return out_dir


@pytest.fixture
def fake_fetch(tmp_path: Path, ros_gen_dir: Path) -> Iterator[RosGraph]:
    """A fresh rosmaster on a free loopback port with the fake Fetch registered on it."""
    # ros_gen_dir has already failed the test if Debian's ROS 1 is missing.
    procs: list[subprocess.Popen[bytes]] = []
    port = 0
    try:
        for _attempt in range(3):
            # Another process may take the free port before rosmaster binds it; retry then.
            port = _free_port()
            master_uri = f"http://127.0.0.1:{port}/"
            graph = RosGraph(
                master_uri=master_uri,
                env=clean_env(
                    ROS_MASTER_URI=master_uri,
                    # Loopback only: rospy then binds and advertises 127.0.0.1.
                    ROS_IP="127.0.0.1",
                    ROS_HOME=str(tmp_path / "ros_home"),
                    ROS_LOG_DIR=str(tmp_path / "ros_log"),
                    PYTHONPATH=str(ros_gen_dir),
                    PYTHONUNBUFFERED="1",
                ),
                log_dir=tmp_path,
            )
            master = _spawn([str(ROSMASTER), "--core", "-p", str(port)], graph, "rosmaster")
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            while master.poll() is None and not _port_open(port):
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            if master.poll() is None:
                procs.append(master)
                break
        else:
            pytest.fail(f"rosmaster did not start; logs in {tmp_path}")
        _wait_until(lambda: isinstance(graph.published_topics(), set), procs, "rosmaster", tmp_path)
        procs.append(_spawn([str(DEBIAN_PYTHON), str(FAKE_FETCH)], graph, "fake_fetch"))
        _wait_until(
            lambda: set(FAKE_FETCH_TOPICS) <= graph.published_topics(),
            procs,
            "fake_fetch",
            tmp_path,
        )
        yield graph
    finally:
        for proc in reversed(procs):
            _stop(proc)
    leftovers = [p.args for p in procs if p.poll() is None]
    assert not leftovers, f"processes survived teardown: {leftovers}"
    assert not _port_open(port), f"something still listens on the master port {port}"


def _spawn(command: list[str], graph: RosGraph, name: str) -> subprocess.Popen[bytes]:
    log = open(graph.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - the child owns it
    with log:
        return subprocess.Popen(
            command,
            env=graph.env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,  # the only way to set a parent-death signal
        )
