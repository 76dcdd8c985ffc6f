"""Small hosts simulated on this machine, for benchmarks and tests of scale-out.

A simulated host is a network namespace of its own, linked to this machine's namespace (the
planner's host) by a veth pair, and a CPU quota (a cgroup v1 ``cpu`` group) that every
process started on it joins before it runs. The link's delay comes from ``tc netem`` where
the kernel has it (``CONFIG_NET_SCH_NETEM``); where it does not, the link has none, and
:attr:`SimulatedHost.delay_ms` says 0. Root only; everything made is removed on exit, the
processes on a host killed first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from cotransport.errors import CotransportError

CGROUP_CPU = Path("/sys/fs/cgroup/cpu")
#: The quota's period (µs): short, so that a host of a quarter core runs a quarter of every
#: 10 ms rather than a burst of 25 ms then 75 ms of nothing.
PERIOD_US = 10_000


class HostsError(CotransportError):
    """Simulated hosts cannot be made here (not root, no ``ip``, no cgroup v1 cpu)."""


@dataclass(frozen=True)
class SimulatedHost:
    """One host: its namespace, its link's addresses, its CPU quota and link delay."""

    name: str
    namespace: str
    address: str  # this host's end of the link
    planner_address: str  # the planner's end, which this host reaches the router at
    cgroup: Path
    cores: float
    delay_ms: float

    def prefix(self) -> list[str]:
        """The command prefix that runs a program on this host: in its namespace, in its
        CPU group from its first instruction."""
        # the group first: `ip netns exec` mounts a /sys of the namespace's own
        join = f"echo $$ > {self.cgroup / 'cgroup.procs'} && exec ip netns exec {self.namespace}"
        return ["sh", "-c", f'{join} "$@"', "sh"]

    def pids(self) -> list[int]:
        return [int(p) for p in _ip("netns", "pids", self.namespace, check=False).split()]


@contextlib.contextmanager
def cpu_group(cores: float, tag: str = "ctcpu") -> Iterator[list[str]]:
    """A CPU quota of ``cores`` (a cgroup v1 group) for processes started with the command
    prefix this yields; the group is removed on exit (stop its processes first).

    Raises:
        HostsError: not root, or no cgroup v1 cpu controller.
    """
    check_can_make_hosts()
    group = CGROUP_CPU / f"{tag}{os.getpid() % 100000}-{time.monotonic_ns() % 10**6}"
    group.mkdir()
    try:
        (group / "cpu.cfs_period_us").write_text(str(PERIOD_US))
        (group / "cpu.cfs_quota_us").write_text(str(max(1000, round(cores * PERIOD_US))))
        yield ["sh", "-c", f'echo $$ > {group / "cgroup.procs"} && exec "$@"', "sh"]
    finally:
        _remove_group(group)


def _remove_group(group: Path) -> None:
    for _ in range(50):  # killed processes leave the group as they are reaped
        try:
            group.rmdir()
            return
        except FileNotFoundError:
            return
        except OSError:
            time.sleep(0.1)


def _ip(*args: str, check: bool = True) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if check and done.returncode != 0:
        raise HostsError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


def check_can_make_hosts() -> None:
    """Raises HostsError naming what is missing for simulated hosts."""
    if os.geteuid() != 0:
        raise HostsError("simulated hosts need root (network namespaces, CPU quotas)")
    if shutil.which("ip") is None:
        raise HostsError("simulated hosts need ip: apt-get install iproute2")
    if not (CGROUP_CPU / "cpu.cfs_quota_us").exists():
        raise HostsError(f"simulated hosts need cgroup v1's cpu controller at {CGROUP_CPU}")


def _netem(host: SimulatedHost, device: str, delay_ms: float, on_host: bool) -> bool:
    """Delay ``device``'s egress by ``delay_ms``; False where the kernel has no netem."""
    where = ["ip", "netns", "exec", host.namespace] if on_host else []
    done = subprocess.run(
        [*where, "tc", "qdisc", "add", "dev", device, "root", "netem", "delay", f"{delay_ms}ms"],
        capture_output=True,
        text=True,
        check=False,
    )
    return done.returncode == 0


@contextlib.contextmanager
def simulated_hosts(
    count: int, cores: float = 0.25, delay_ms: float = 0.5, tag: str = "ctsh"
) -> Iterator[list[SimulatedHost]]:
    """``count`` hosts of ``cores`` each, linked to this namespace with ``delay_ms`` each
    way (10.214.<i>.0/30: .1 here, .2 on host i); removed, with their processes, on exit.

    Raises:
        HostsError: not root, no ``ip``, or no cgroup v1 cpu controller.
    """
    check_can_make_hosts()
    tag = f"{tag}{os.getpid() % 100000}"
    hosts: list[SimulatedHost] = []
    try:
        for i in range(1, count + 1):
            name = f"{tag}-h{i}"
            cgroup = CGROUP_CPU / name
            cgroup.mkdir()
            (cgroup / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (cgroup / "cpu.cfs_quota_us").write_text(str(max(1000, round(cores * PERIOD_US))))
            _ip("netns", "add", name)
            host = SimulatedHost(name, name, f"10.214.{i}.2", f"10.214.{i}.1", cgroup, cores, 0.0)
            hosts.append(host)
            _ip("-n", name, "link", "set", "lo", "up")
            here = f"{tag}-{i}"  # this namespace's end of the link
            _ip("link", "add", here, "type", "veth", "peer", "name", "eth0", "netns", name)
            _ip("addr", "add", f"{host.planner_address}/30", "dev", here)
            _ip("link", "set", here, "up")
            _ip("-n", name, "addr", "add", f"{host.address}/30", "dev", "eth0")
            _ip("-n", name, "link", "set", "eth0", "up")
            both_ways = delay_ms > 0 and _netem(host, here, delay_ms, False)
            if both_ways and _netem(host, "eth0", delay_ms, True):
                hosts[-1] = dataclasses.replace(host, delay_ms=delay_ms)
        yield hosts
    finally:
        for host in hosts:
            for pid in host.pids():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        for host in hosts:
            _ip("netns", "del", host.namespace, check=False)  # the veth pair goes with it
            _remove_group(host.cgroup)
        for i in range(1, len(hosts) + 1):  # gone once the namespace's last process is
            _wait_gone(f"{tag}-{i}")  # reaped: the next hosts reuse the names and addresses
        for i in range(1, count + 1):  # made before its namespace, if that failed
            with contextlib.suppress(OSError):
                (CGROUP_CPU / f"{tag}-h{i}").rmdir()


def _wait_gone(link: str, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while _ip("link", "show", link, check=False) and time.monotonic() < end:
        time.sleep(0.05)


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) a process has used so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks
