"""The embedded stack: router, sim, predictor and pose workers as local processes.

Zenoh on loopback, no Docker. Every process is a real service started the way a deployment
starts it (``python -m cotransport.services.<name>``); they die with this process (Linux
parent-death signal) and are stopped on exit: SIGTERM, then SIGKILL after a grace period.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

_PR_SET_PDEATHSIG = 1
#: Where a peer of a local stack listens for the others (a free port on loopback).
PEER_LISTEN = "tcp/127.0.0.1:0"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class Stack:
    """A running local stack; use :func:`local_stack`."""

    endpoint: str
    log_dir: Path
    mode: str = "client"
    processes: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def zenoh_args(self) -> list[str]:
        """The Zenoh options of a process of this stack."""
        args = ["--connect", self.endpoint]
        if self.mode == "peer":
            args += ["--mode", "peer", "--listen", PEER_LISTEN]
        return args

    def start(
        self,
        name: str,
        module: str,
        *args: str,
        connect: bool = True,
        prefix: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
    ) -> None:
        """Start ``python -m module args`` (connected to the router) as ``name``; ``prefix``
        goes before the interpreter (``ip netns exec NS`` starts it on another "host"),
        ``env`` adds to this process's environment."""
        argv = [*prefix, sys.executable, "-m", module, *args]
        if connect:
            argv += self.zenoh_args()
        log = (self.log_dir / f"{name}.log").open("wb")
        self.processes[name] = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
            env={**os.environ, **env} if env else None,
        )
        log.close()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Signal one process (tests kill workers and routers on purpose)."""
        self.processes[name].send_signal(sig)
        self.processes[name].wait(10)

    def alive(self) -> list[str]:
        return [n for n, p in self.processes.items() if p.poll() is None]

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Until every process has logged that it serves (``serve()``'s "<name> ready"):
        what is published before a service subscribes never reaches it."""
        waiting = dict(self.processes)
        deadline = time.monotonic() + timeout_s
        while waiting:
            for name, proc in list(waiting.items()):
                log = (self.log_dir / f"{name}.log").read_text(errors="replace")
                if any(line.endswith(" ready") for line in log.splitlines()):
                    del waiting[name]
                elif proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode}:\n{log[-2000:]}")
            if waiting and time.monotonic() > deadline:
                raise TimeoutError(f"not ready after {timeout_s:.0f} s: {', '.join(waiting)}")
            time.sleep(0.05)

    def stop(self, grace_s: float = 5.0) -> None:
        for proc in self.processes.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        for proc in self.processes.values():
            try:
                proc.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def local_stack(
    log_dir: Path,
    workers: int = 2,
    port: int | None = None,
    services: Sequence[str] = ("sim", "predictor"),
    mode: str = "client",
    viz_port: int | None = None,
    sims: int = 0,
    viz_v1_port: int | None = None,
) -> Iterator[Stack]:
    """Router on 127.0.0.1, the given services and ``workers`` pose workers.

    Args:
        sims: Also start this many simulator replicas (``--id s0``, ``s1``, …; process
            names ``sim-s0``, …), beside the default simulator of ``services``.
        viz_port: Also start the live view (``cotransport-viz``, robot ``fetch0``) serving
            Foxglove on ws://127.0.0.1:<viz_port>.
        viz_v1_port: The view's port of the older subprotocol ``foxglove.websocket.v1``
            (Lichtblick); None: any free one.
        mode: ``client``: every message goes through the router; ``peer``: the services
            are peers that find each other through the router and then talk directly
            (:data:`PEER_LISTEN`, the router for discovery only).
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    stack = Stack(endpoint, log_dir, mode)
    try:
        stack.start("router", "cotransport.apps.router", "--listen", endpoint, connect=False)
        for name in services:
            stack.start(name, f"cotransport.services.{name}")
        for i in range(workers):
            stack.start(f"worker{i}", "cotransport.services.pose_worker", "--id", f"w{i}")
        for i in range(sims):
            stack.start(f"sim-s{i}", "cotransport.services.sim", "--id", f"s{i}")
        if viz_port is not None:
            v1_port = str(viz_v1_port if viz_v1_port is not None else free_port())
            stack.start(
                "viz", "cotransport.services.viz", "--port", str(viz_port), "--v1-port", v1_port
            )
        stack.wait_ready()
        yield stack
    finally:
        stack.stop()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
