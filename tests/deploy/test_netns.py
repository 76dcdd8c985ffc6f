"""Workers on other machines, with network namespaces as the machines, over mutual TLS.

Host A runs the router (deploy/zenoh/router-tls.json5: plain TCP on its loopback for the
local services, mutual TLS on 7448 for everyone else, access control by certificate), the
sim, the predictor and the planner; hosts B and C each run a pose worker that connects to
A over its own veth link with its own certificate (deploy/zenoh/client-tls.json5,
deploy/tls/make-certs.sh). Then: both workers join and do the work; nodes with the wrong
certificate are refused and a worker's certificate grants only the worker's keys; B's link
is cut mid-run and no control step is lost; the router is killed and restarted mid-run.
Addresses are 10.213.{1,2}.0/30 and exist only inside these namespaces. Fault timings go
to results/deploy/netns-timings.json; nothing asserts a time.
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from cotransport.apps.stack import Stack

from .helpers import REPO, in_process_cost, wait_for

pytestmark = pytest.mark.timeout(900)

HOSTS = ("a", "b", "c")
ADDRESS = {"b": ("10.213.1.1", "10.213.1.2"), "c": ("10.213.2.1", "10.213.2.2")}  # (A, host)
LOCAL = "tcp/127.0.0.1:7447"
TLS_PORT = 7448
WORKERS = {"b": "w-b", "c": "w-c"}
TIMINGS = REPO / "results" / "deploy" / "netns-timings.json"
PLANNER = "tests.deploy.netns_planner"
PROBE = "tests.deploy.netns_probe"


def ip(*args: str, check: bool = True) -> str:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if check and proc.returncode != 0:
        raise AssertionError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc.stdout


@dataclass
class Hosts:
    """Three network namespaces: A (router, planner side) linked to B and to C by veths."""

    prefix: str
    timings: dict[str, float] = field(default_factory=dict)

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def on(self, host: str) -> tuple[str, ...]:
        """The command prefix that runs a process on ``host`` (with this checkout importable,
        for the test's own planner and probe modules)."""
        return ("ip", "netns", "exec", self.ns(host), "env", f"PYTHONPATH={REPO}")

    def link(self, host: str, up: bool) -> None:
        ip("-n", self.ns(host), "link", "set", "to-a", "up" if up else "down")

    def router_endpoint(self, host: str) -> str:
        return f"tls/{ADDRESS[host][0]}:{TLS_PORT}"


def namespace_pids(name: str) -> list[int]:
    return [int(p) for p in ip("netns", "pids", name, check=False).split()]


@pytest.fixture(scope="module")
def hosts() -> Iterator[Hosts]:
    if os.geteuid() != 0:
        pytest.fail("the multi-host tests make network namespaces: run them as root (CI does)")
    for tool in ("ip", "openssl"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is missing: apt-get install iproute2 openssl")
    net = Hosts(f"ct{os.getpid() % 100000}")
    try:
        for host in HOSTS:
            ip("netns", "add", net.ns(host))
            ip("-n", net.ns(host), "link", "set", "lo", "up")
        for host, (a_address, address) in ADDRESS.items():
            # Both ends are made inside the namespaces: nothing appears on this machine.
            ip("-n", net.ns("a"), "link", "add", f"to-{host}", "type", "veth",
               "peer", "name", "to-a", "netns", net.ns(host))  # fmt: skip
            ip("-n", net.ns("a"), "addr", "add", f"{a_address}/30", "dev", f"to-{host}")
            ip("-n", net.ns("a"), "link", "set", f"to-{host}", "up")
            ip("-n", net.ns(host), "addr", "add", f"{address}/30", "dev", "to-a")
            ip("-n", net.ns(host), "link", "set", "to-a", "up")
        yield net
    finally:
        for host in HOSTS:
            name = net.ns(host)
            for pid in namespace_pids(name):
                os.kill(pid, signal.SIGKILL)
            ip("netns", "del", name, check=False)
        left = [n for n in ip("netns", "list").split() if n.startswith(f"{net.prefix}-")]
        assert not left, f"namespaces left: {left}"
        TIMINGS.parent.mkdir(parents=True, exist_ok=True)
        TIMINGS.write_text(json.dumps(net.timings, indent=2) + "\n")
        print(f"\nnetns timings ({TIMINGS}):", json.dumps(net.timings))


@dataclass(frozen=True)
class Certs:
    folder: Path
    other_ca: Path  # a second CA, which the router does not trust

    def config(self, template: str, node: str, out: Path, ca: Path | None = None,
               with_cert: bool = True) -> Path:  # fmt: skip
        """deploy/zenoh/<template> with this test's files in place of /etc/cotransport/tls."""
        folder = ca or self.folder
        text = (REPO / "deploy" / "zenoh" / template).read_text()
        text = text.replace("/etc/cotransport/tls/ca.pem", str(self.folder / "ca.pem"))
        text = text.replace("/etc/cotransport/tls/node.pem", str(folder / f"{node}.pem"))
        text = text.replace("/etc/cotransport/tls/node.key", str(folder / f"{node}.key"))
        if not with_cert:
            text = "\n".join(
                line for line in text.splitlines() if "connect_certificate" not in line
                and "connect_private_key" not in line
            )  # fmt: skip
        path = (
            out / f"{template.removesuffix('.json5')}-{node}{'' if with_cert else '-nocert'}.json5"
        )
        path.write_text(text)
        return path


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    folder = tmp_path_factory.mktemp("certs")
    other = tmp_path_factory.mktemp("other-ca")
    sans = ",".join(a for a, _ in ADDRESS.values())
    make = [str(REPO / "deploy" / "tls" / "make-certs.sh"), "-o"]
    nodes = [f"router:{sans}", "recorder", "sim", "pose-worker@worker-b",
             "pose-worker@worker-c", "intruder"]  # fmt: skip
    subprocess.run([*make, str(folder), *nodes], check=True, capture_output=True)
    subprocess.run([*make, str(other), "pose-worker@rogue"], check=True, capture_output=True)
    return Certs(folder, other)


def start_router(stack: Stack, hosts: Hosts, config: Path) -> None:
    stack.start(
        "router", "cotransport.apps.router", "--zenoh-config", str(config),
        "--listen", LOCAL, "--listen", f"tls/0.0.0.0:{TLS_PORT}",
        connect=False, prefix=hosts.on("a"),
    )  # fmt: skip


class NetStack(Stack):
    """The processes of every host, and the router's config (to start it again)."""

    router_config: Path


@pytest.fixture(scope="module")
def stack(
    hosts: Hosts, certs: Certs, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[NetStack]:
    out = tmp_path_factory.mktemp("netns")
    running = NetStack(LOCAL, out / "logs")
    running.log_dir.mkdir()
    running.router_config = certs.config("router-tls.json5", "router", out)
    try:
        start_router(running, hosts, running.router_config)
        for service in ("sim", "predictor"):
            running.start(service, f"cotransport.services.{service}", prefix=hosts.on("a"))
        for host, worker in WORKERS.items():
            config = certs.config("client-tls.json5", f"worker-{host}", out)
            running.start(
                worker, "cotransport.services.pose_worker", "--id", worker,
                "--zenoh-config", str(config), "--connect", hosts.router_endpoint(host),
                connect=False, prefix=hosts.on(host),
            )  # fmt: skip
        yield running
    finally:
        running.stop()


@dataclass
class Planned:
    live: list[str]
    result: dict[str, Any] | None
    steps: list[dict[str, Any]]


def planner(stack: Stack, hosts: Hosts, name: str, spec: dict[str, Any] | None = None,
            workers: int = 2, timeout_s: float = 30, *options: str) -> None:  # fmt: skip
    """The test's planner on host A (tests/deploy/netns_planner.py; ``options`` are its
    flags)."""
    args = ["--workers", str(workers), "--timeout", str(timeout_s), *options]
    if spec is not None:
        args += ["--spec", json.dumps(spec)]
    stack.start(name, PLANNER, *args, prefix=hosts.on("a"))


def progress(stack: Stack, name: str) -> int:
    lines = (stack.log_dir / f"{name}.log").read_text().splitlines()
    steps = [int(line.split()[1]) for line in lines if line.startswith("progress ")]
    return steps[-1] if steps else 0


def finished(stack: Stack, name: str, timeout_s: float = 180) -> Planned:
    code = stack.processes[name].wait(timeout_s)
    log = (stack.log_dir / f"{name}.log").read_text()
    assert code == 0, f"{name} exited with {code}:\n{log[-3000:]}"
    lines = [json.loads(line) for line in log.splitlines() if line.startswith("{")]
    live = next(line["live"] for line in lines if "live" in line)
    done = next((line for line in lines if "result" in line), None)
    return Planned(live, done["result"] if done else None, done["steps"] if done else [])


def live_workers(
    stack: Stack, hosts: Hosts, name: str, n: int = 2, timeout_s: float = 30
) -> list[str]:
    planner(stack, hosts, name, workers=n, timeout_s=timeout_s)
    return finished(stack, name, timeout_s + 30).live


def same_as_in_process(result: dict[str, Any], spec: dict[str, Any]) -> bool:
    expected = in_process_cost({"variant": "PO-HU", **spec})
    return bool(abs(result["cost_total"][0] - expected) <= 1e-9 * expected)


def test_workers_on_two_hosts_join_and_do_the_work(stack: Stack, hosts: Hosts) -> None:
    spec = {"trajectory": "A", "n_points": 150}
    planner(stack, hosts, "plan-join", spec)
    done = finished(stack, "plan-join")
    assert done.live == ["w-b", "w-c"]
    assert done.result is not None
    assert done.result["steps"] == 149
    assert same_as_in_process(done.result, spec)
    # one robot's 12 candidates go to one worker a step, the two taking turns (one late
    # twice on a loaded machine is left out for a second): both take part
    for worker in ("w-b", "w-c"):
        assert any(worker in step["sources"] for step in done.steps), worker
    hosts.timings["join_steps_past_the_deadline"] = sum(
        not step["deadline_met"] for step in done.steps
    )


def test_an_experiment_with_workers_on_two_hosts(stack: Stack, hosts: Hosts) -> None:
    """A batch of 100 trials: every step's candidates split between both hosts' workers,
    every trial's C_total that of the in-process engine. The planner spreads every step
    over both workers and waits for their replies (--spread --patient), so that where the
    work goes is the test's choice, not the machine's speed's."""
    spec = {"trajectory": "B", "n_points": 150, "lanes": 100}
    planner(stack, hosts, "plan-batch", spec, 2, 30, "--spread", "--patient")
    done = finished(stack, "plan-batch")
    assert done.result is not None
    costs = done.result["cost_total"]
    assert len(costs) == 100
    for trial in (0, 37, 99):
        expected = in_process_cost({"variant": "PO-HU", "trajectory": "B", "n_points": 150,
                                    "trial": trial})  # fmt: skip
        assert abs(costs[trial] - expected) <= 1e-9 * expected
    assert all(set(s["sources"]) == {"w-b", "w-c"} for s in done.steps), done.steps
    # the router's plain listener is on A's loopback only: not reachable from B
    probe = "import socket; socket.create_connection(('10.213.1.1', 7447), 2)"
    proc = subprocess.run([*hosts.on("b"), sys.executable, "-c", probe], capture_output=True)
    assert proc.returncode != 0
    assert b"ConnectionRefusedError" in proc.stderr


def test_only_the_right_certificates_get_in(
    stack: Stack, hosts: Hosts, certs: Certs, tmp_path: Path
) -> None:
    """A worker with another CA's certificate, or none, never connects; one with this CA's
    certificate but another name connects and is denied everything; a pose worker's
    certificate is denied every key but the workers'."""
    endpoint = hosts.router_endpoint("b")
    intruders = {
        "w-rogue": certs.config("client-tls.json5", "rogue", tmp_path, ca=certs.other_ca),
        "w-nocert": certs.config("client-tls.json5", "worker-b", tmp_path, with_cert=False),
        "w-intruder": certs.config("client-tls.json5", "intruder", tmp_path),
    }
    for worker, config in intruders.items():
        stack.start(
            worker, "cotransport.services.pose_worker", "--id", worker,
            "--zenoh-config", str(config), "--connect", endpoint,
            connect=False, prefix=hosts.on("b"),
        )  # fmt: skip
    probes = {
        "recorder": certs.config("client-tls.json5", "recorder", tmp_path),  # allowed
        "sim": certs.config("client-tls.json5", "sim", tmp_path),  # allowed
        "worker": certs.config("client-tls.json5", "worker-b", tmp_path),
        "intruder": intruders["w-intruder"],
        "rogue": intruders["w-rogue"],
        "nocert": intruders["w-nocert"],
    }
    for name, config in probes.items():
        stack.start(
            f"probe-{name}", PROBE, "--name", name, "--seconds", "4",
            "--zenoh-config", str(config), "--connect", endpoint,
            connect=False, prefix=hosts.on("b"),
        )  # fmt: skip
    reports = {}
    for name in probes:
        assert stack.processes[f"probe-{name}"].wait(60) == 0
        log = (stack.log_dir / f"probe-{name}.log").read_text().splitlines()
        reports[name] = json.loads(next(line for line in log if line.startswith("{")))
    assert reports["rogue"]["opened"] is False  # TLS handshake refused: unknown CA
    assert reports["nocert"]["opened"] is False  # mutual TLS: no certificate, no link
    assert reports["recorder"]["probes"] == ["sim"]  # the services see each other...
    assert reports["sim"]["probes"] == ["recorder"]  # ...and nobody else's puts arrive
    for name in ("worker", "intruder"):
        assert reports[name]["opened"] is True
        assert reports[name] == {"opened": True, "seen": 0, "probes": []}, name
    assert live_workers(stack, hosts, "plan-certs") == ["w-b", "w-c"]
    for worker in intruders:
        # SIGKILL: a client still waiting for its first connection is inside zenoh.open,
        # which no Python signal handler interrupts (it would take the 10 s grace period).
        stack.kill(worker, signal.SIGKILL)


def test_cutting_a_hosts_link_mid_run_loses_no_step(stack: Stack, hosts: Hosts) -> None:
    """B's link cut 60 steps into a run of 499 (paced at 10 ms a step at least, so that the
    cut falls inside it whatever the machine's speed)."""
    spec = {"trajectory": "A"}  # 499 steps
    planner(stack, hosts, "plan-cut", spec, 2, 30, "--pace-s", "0.01")
    wait_for("the run to be 60 steps in", lambda: progress(stack, "plan-cut") >= 60, 120, 0.02)
    cut_ns = time.time_ns()
    hosts.link("b", up=False)
    done = finished(stack, "plan-cut")
    hosts.link("b", up=True)
    restored = time.monotonic()
    assert done.result is not None
    assert done.result["steps"] == 499
    assert same_as_in_process(done.result, spec)
    after = [s for s in done.steps if s["t_ns"] > cut_ns + 50_000_000]
    assert after, "the run ended right after the cut"
    assert not any("w-b" in s["sources"] for s in after)  # nothing crosses a dead link
    # C goes on (a part late on this 2-core machine is scored locally now and then)
    assert sum("w-c" in s["sources"] for s in after) >= 0.9 * len(after)
    # B's part is scored in the planner until B is dropped, or never, where B's token went
    # before its next share did (a fast machine): both keep every step
    fallback = [s for s in after if "local" in s["sources"]]
    lease_s = (fallback[-1]["t_ns"] - cut_ns) / 1e9 if fallback else 0.0
    hosts.timings.update(
        link_cut_steps_past_tau=sum(not s["deadline_met"] for s in done.steps),
        link_cut_steps_after=len(after),
        link_cut_steps_scored_locally=len(fallback),
        link_cut_until_worker_dropped_s=round(lease_s, 2),
        link_cut_max_plan_ms=round(max(s["plan_us"] for s in after) / 1e3, 1),
        normal_max_plan_ms=round(
            max(s["plan_us"] for s in done.steps if s["t_ns"] < cut_ns) / 1e3, 1
        ),
    )
    assert live_workers(stack, hosts, "plan-rejoin") == ["w-b", "w-c"]  # B is back
    hosts.timings["link_restored_to_worker_rejoined_s"] = round(time.monotonic() - restored, 2)


def test_a_router_restart_mid_run_is_survived(stack: NetStack, hosts: Hosts) -> None:
    """The router killed 60 steps into a run of 249 and restarted a second later (the run
    paced at 20 ms a step at least, so that the outage falls inside it)."""
    spec = {"trajectory": "A", "n_points": 250}
    planner(stack, hosts, "plan-restart", spec, 2, 30, "--pace-s", "0.02")
    wait_for("the run to be 60 steps in", lambda: progress(stack, "plan-restart") >= 60, 120, 0.02)
    started = time.monotonic()
    stack.kill("router", signal.SIGKILL)
    time.sleep(1.0)
    start_router(stack, hosts, stack.router_config)
    done = finished(stack, "plan-restart")
    hosts.timings["router_restart_to_run_end_s"] = round(time.monotonic() - started, 2)
    assert done.result is not None, "the run did not survive the router restart"
    assert done.result["steps"] == 249
    assert same_as_in_process(done.result, spec)
    assert live_workers(stack, hosts, "plan-after-restart") == ["w-b", "w-c"]
    hosts.timings["router_restart_to_workers_back_s"] = round(time.monotonic() - started, 2)
