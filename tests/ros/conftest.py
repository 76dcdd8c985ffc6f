"""Fixtures that run a real ROS 1 graph: Debian's rosmaster, the fake Fetch node, the bridge.

pytest runs in the project's virtual environment, which has no rospy, so nothing here imports
ROS. Every ROS process (rosmaster, ``fake_fetch.py``, ``fetch_probe.py``) runs under Debian's
``/usr/bin/python3`` with a clean environment; the tests read what the probe prints. That
keeps the tests independent of how the venv was made, and the ROS side on the interpreter
Debian built it for. The bridge is the one process that holds both: it runs from the venv
(``python -m cotransport.services.fetch_bridge``, next to a local Zenoh stack) and reaches
Debian's rospy itself (``services/fetch_bridge/ros_env.py``).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import subprocess
import time
import xmlrpc.client
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import pytest

from cotransport.apps.stack import Stack, local_stack
from cotransport.numerics.kinematics import CARRY_POSTURE, DEFAULT_TORSO_HEIGHT_M

from .bridge_helpers import BRIDGE_MODULE, ROBOT

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[1]
BRIDGE_DIR = REPO_ROOT / "services" / "fetch_bridge"
GENERATE_MSGS = BRIDGE_DIR / "generate_msgs.py"
APT_PACKAGES = BRIDGE_DIR / "apt-packages.txt"
FAKE_FETCH = HERE / "fake_fetch.py"
FETCH_PROBE = HERE / "fetch_probe.py"
FAKE_TRACKER = HERE / "fake_tracker.py"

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
    background: list[BackgroundProbe] = field(default_factory=list)

    def published_topics(self) -> set[str]:
        """Topics that have at least one publisher, as the master sees them."""
        master = xmlrpc.client.ServerProxy(self.master_uri)
        state: Any = master.getSystemState("/pytest")
        code, _, (publishers, _, _) = state
        return {topic for topic, nodes in publishers if nodes} if code == 1 else set()

    def start_probe(self, *args: str, script: Path = FETCH_PROBE) -> BackgroundProbe:
        """Start ``fetch_probe.py args`` (or another ``script`` that prints a ready line and
        a report, ``fake_tracker.py``) and return at once: it runs beside the test."""
        proc = subprocess.Popen(
            [str(DEBIAN_PYTHON), str(script), *args],
            env=self.env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            preexec_fn=_die_with_parent,
        )
        probe = BackgroundProbe(proc, " ".join([script.name, *args]))
        self.background.append(probe)
        return probe

    def stop_background(self) -> None:
        for probe in self.background:
            _stop(probe.proc)
            for pipe in (probe.proc.stdout, probe.proc.stderr):
                if pipe is not None:
                    pipe.close()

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


@dataclass
class BackgroundProbe:
    """A ``fetch_probe.py`` running beside the test: wait for it to be ready, then read it."""

    proc: subprocess.Popen[bytes]
    what: str

    def wait_ready(self, timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        """Block until the probe prints its ``{"ready": true}`` line."""
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else b""
        if not line.strip() or not json.loads(line).get("ready"):
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            pytest.fail(f"{self.what} never got ready:\n{err.decode()}", pytrace=False)

    def report(self, timeout_s: float = 60.0) -> dict[str, Any]:
        """Wait for the probe to end; its JSON report."""
        out, err = self.proc.communicate(timeout=timeout_s)
        lines = out.decode().strip().splitlines()
        if self.proc.returncode != 0 or not lines:
            pytest.fail(
                f"{self.what} exited {self.proc.returncode}:\n{err.decode()}",
                pytrace=False,
            )
        report: dict[str, Any] = json.loads(lines[-1])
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


@contextlib.contextmanager
def running_graph(
    log_dir: Path, ros_gen_dir: Path, fake_args: Sequence[str] = ()
) -> Iterator[RosGraph]:
    """A fresh rosmaster on a free loopback port with the fake Fetch registered on it.

    Args:
        log_dir: where the processes' logs and ROS's files go.
        ros_gen_dir: the generated control_msgs (on the ROS processes' PYTHONPATH).
        fake_args: extra arguments of ``fake_fetch.py`` (``_param:=value`` remappings).
    """
    procs: list[subprocess.Popen[bytes]] = []
    port = 0
    graph: RosGraph | None = None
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
                    ROS_HOME=str(log_dir / "ros_home"),
                    ROS_LOG_DIR=str(log_dir / "ros_log"),
                    PYTHONPATH=str(ros_gen_dir),
                    PYTHONUNBUFFERED="1",
                ),
                log_dir=log_dir,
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
            pytest.fail(f"rosmaster did not start; logs in {log_dir}")
        assert graph is not None
        ready_graph = graph
        _wait_until(
            lambda: isinstance(ready_graph.published_topics(), set), procs, "rosmaster", log_dir
        )
        procs.append(_spawn([str(DEBIAN_PYTHON), str(FAKE_FETCH), *fake_args], graph, "fake_fetch"))
        _wait_until(
            lambda: set(FAKE_FETCH_TOPICS) <= ready_graph.published_topics(),
            procs,
            "fake_fetch",
            log_dir,
        )
        yield graph
    finally:
        if graph is not None:
            graph.stop_background()
        for proc in reversed(procs):
            _stop(proc)
    leftovers = [p.args for p in procs if p.poll() is None]
    assert not leftovers, f"processes survived teardown: {leftovers}"
    assert not _port_open(port), f"something still listens on the master port {port}"


@pytest.fixture
def fake_fetch(tmp_path: Path, ros_gen_dir: Path) -> Iterator[RosGraph]:
    """A fresh rosmaster on a free loopback port with the fake Fetch registered on it."""
    # ros_gen_dir has already failed the test if Debian's ROS 1 is missing.
    with running_graph(tmp_path, ros_gen_dir) as graph:
        yield graph


#: The fake Fetch as a run starts on the real one: torso at the model's height, arm at the
#: carry posture (the sim's start).
CARRY_ARGS = (
    f"_torso_lift_m:={DEFAULT_TORSO_HEIGHT_M}",
    f"_arm_positions:={list(CARRY_POSTURE[1:])}",
)


@pytest.fixture
def carrying_fetch(tmp_path: Path, ros_gen_dir: Path) -> Iterator[RosGraph]:
    """The fake Fetch at the carry posture, ready for a run."""
    with running_graph(tmp_path, ros_gen_dir, CARRY_ARGS) as graph:
        yield graph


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


def ros_client_env(graph: RosGraph) -> dict[str, str]:
    """The ROS variables a bridge (a venv process) needs to join ``graph``."""
    return {k: graph.env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR")}


@dataclass
class BridgeStack:
    """A local Zenoh stack with the bridge process, in front of the fake Fetch.

    Attributes:
        expected_status: the bridge's exit status that teardown accepts (0: a clean stop).
    """

    stack: Stack
    graph: RosGraph
    expected_status: int = 0

    @property
    def endpoint(self) -> str:
        return self.stack.endpoint

    def log(self, name: str = "bridge") -> str:
        return (self.stack.log_dir / f"{name}.log").read_text(errors="replace")

    def wait_log(self, text: str, count: int = 1, timeout_s: float = 30.0) -> str:
        """The bridge's log once ``text`` is in it ``count`` times (the bridge has acted on
        what the test sent); fails after ``timeout_s``, which only bounds a hang."""
        end = time.monotonic() + timeout_s
        while (log := self.log()).count(text) < count:
            assert time.monotonic() < end, f"{text!r} not {count} times in the bridge's log"
            time.sleep(0.02)
        return log


BridgeStarter = Callable[..., BridgeStack]


@pytest.fixture
def start_bridge(
    carrying_fetch: RosGraph, ros_gen_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[BridgeStarter]:
    """Starts a router, the given services and pose workers, and the bridge process.

    ``start(*bridge_args, workers=0, services=())``; everything stops at teardown, the
    bridge first (before the fake Fetch and its master), and it must exit cleanly.
    """
    started: list[BridgeStack] = []
    with contextlib.ExitStack() as exits:

        def start(*bridge_args: str, workers: int = 0, services: Sequence[str] = ()) -> BridgeStack:
            for name, value in ros_client_env(carrying_fetch).items():
                monkeypatch.setenv(name, value)  # the bridge process inherits them
            stack = exits.enter_context(
                local_stack(tmp_path / "stack", workers=workers, services=services)
            )
            stack.start(
                "bridge",
                BRIDGE_MODULE,
                "--robot",
                ROBOT,
                "--ros-gen",
                str(ros_gen_dir),
                *bridge_args,
            )
            started.append(BridgeStack(stack, carrying_fetch))
            return started[-1]

        yield start
    for bridge_stack in started:
        stack = bridge_stack.stack
        assert not stack.alive(), f"processes survived teardown: {stack.alive()}"
        status = stack.processes["bridge"].returncode
        assert status == bridge_stack.expected_status, (
            f"the bridge exited with {status}; see {stack.log_dir / 'bridge.log'}"
        )
