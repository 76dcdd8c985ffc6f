"""``cotransport bench-scale`` on one simulated host (a network namespace with a CPU quota):
the experiment over REST equals the same in process, and nothing it made is left."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cotransport.apps.hosts import CGROUP_CPU

pytestmark = pytest.mark.timeout(600)


def leftovers() -> tuple[list[str], list[str]]:
    namespaces = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return (
        [n.split()[0] for n in namespaces.splitlines() if n.startswith("ctsh")],
        [p.name for p in CGROUP_CPU.glob("ctsh*")],
    )


def test_one_small_host_gives_the_numbers_of_in_process(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.fail("bench-scale makes network namespaces and CPU quotas: run as root (CI does)")
    out = tmp_path / "scale.json"
    done = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "bench-scale", "--hosts", "1",
         "--backends", "kinematic", "--scale", "0.125", "--json", str(out)],
        capture_output=True, text=True, timeout=540,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    figures = json.loads(out.read_text())
    assert figures["equal_to_inprocess"] is True
    assert figures["lanes_per_batch"] == 25
    assert figures["trial_steps_per_s"]["kinematic"]["1"] > 0
    shares = figures["cpu_shares"]["kinematic_1"]
    assert {"planner", "worker-h1", "sim-h1"} <= set(shares)
    assert shares["worker-h1"] <= 0.25 * 1.2  # the host's quota held (with /proc's rounding)
    assert leftovers() == ([], [])


def test_without_root_it_refuses_and_says_why(tmp_path: Path) -> None:
    done = subprocess.run(
        ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
         sys.executable, "-m", "cotransport.apps.cli", "bench-scale", "--hosts", "1"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "simulated hosts need root" in done.stderr
