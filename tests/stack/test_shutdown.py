"""SIGTERM stops a service with status 0 at once, whether or not its router is reachable
(a container runtime SIGKILLs what is still running after its grace period)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from cotransport.apps.stack import free_port

SERVICES = [
    "cotransport.services.pose_worker",
    "cotransport.services.sim",
    "cotransport.services.predictor",
]


def start(module: str, *args: str) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", module, *args]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def stop_time(proc: subprocess.Popen[bytes]) -> tuple[int, float]:
    started = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    return proc.wait(30), time.monotonic() - started


@pytest.mark.parametrize("module", SERVICES)
def test_sigterm_with_router_up_gone_and_never_there(module: str) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    waiting = start(module, "--connect", endpoint)  # no router yet: blocked in zenoh.open
    time.sleep(2.0)
    code, seconds = stop_time(waiting)
    assert code == 0
    assert seconds < 2.0
    router = start("cotransport.apps.router", "--listen", endpoint)
    for router_gone in (False, True):
        service = start(module, "--connect", endpoint)
        time.sleep(3.0)
        if router_gone:
            router.kill()
            router.wait(10)
        code, seconds = stop_time(service)
        assert code == 0, (router_gone, code)
        assert seconds < 5.0, (router_gone, seconds)
    if router.poll() is None:
        router.kill()
