"""SIGTERM stops a service with status 0 at once, whether or not its router is reachable
(a container runtime SIGKILLs what is still running after its grace period)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cotransport.apps.stack import free_port

SERVICES = {
    "pose_worker": [],
    "sim": [],
    "predictor": [],
    "recorder": ["record", "--out", "{tmp}/run.mcap"],
    "planner": ["serve", "--port", "{port}", "--data-dir", "{tmp}/api"],
}


def start(module: str, *args: str) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", module, *args]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def service(name: str, tmp: Path, endpoint: str) -> subprocess.Popen[bytes]:
    args = [a.format(tmp=tmp, port=free_port()) for a in SERVICES[name]]
    return start(f"cotransport.services.{name}", *args, "--connect", endpoint)


def stop_time(proc: subprocess.Popen[bytes]) -> tuple[int, float]:
    started = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    return proc.wait(30), time.monotonic() - started


@pytest.mark.parametrize("name", SERVICES)
def test_sigterm_with_router_up_gone_and_never_there(name: str, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    waiting = service(name, tmp_path, endpoint)  # no router yet: blocked in zenoh.open
    time.sleep(2.0)
    code, seconds = stop_time(waiting)
    assert code == 0
    assert seconds < 2.0
    router = start("cotransport.apps.router", "--listen", endpoint)
    for router_gone in (False, True):
        running = service(name, tmp_path, endpoint)
        time.sleep(3.0)
        if router_gone:
            router.kill()
            router.wait(10)
        code, seconds = stop_time(running)
        assert code == 0, (router_gone, code)
        assert seconds < 5.0, (router_gone, seconds)
    if router.poll() is None:
        router.kill()
