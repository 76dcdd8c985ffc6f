"""What the live view costs the control loop: the same trials through one local stack with no
view, with the view and no client, with a Foxglove client reading everything, and with the
bad clients of the test suite (garbage frames, a subscribe storm, a reader that never reads).

Conditions take turns, round after round, on one stack (the view is started and stopped
between them), so that they share the machine's load. Prints, per condition: planning time
per step (median, 99th percentile, max; ms), missed deadlines (planning over τ = 100 ms),
C_total (equal in every condition: the view changes no number), the view's CPU time per step,
and the ratios to the stack without a view.
Run: ``.venv/bin/python scripts/bench_viz.py [--rounds 3] [--n-points 100]`` (about 1 min).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zenoh

from cotransport.apps.stack import Stack, free_port, local_stack
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec
from cotransport.wire.messages import Contract

TESTS = Path(__file__).resolve().parents[1] / "tests"  # its Foxglove clients: stack/*.py
CONDITIONS = ("no view", "view, no client", "view, 1 client", "view, bad clients")


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def clients(module: str, port: int) -> Iterator[None]:
    """The test suite's reading client (``stack.foxglove_client``) or bad clients
    (``stack.bad_clients``), in a process of their own: none shares the planner's
    interpreter."""
    process = subprocess.Popen(
        [sys.executable, "-m", module, str(port)], cwd=TESTS, stdout=subprocess.PIPE, text=True
    )
    assert process.stdout is not None
    assert process.stdout.readline().strip() == "ready"
    try:
        yield
    finally:
        process.terminate()
        process.communicate(timeout=30)


def start_view(stack: Stack, port: int) -> None:
    stack.start("viz", "cotransport.services.viz", "--port", str(port), "--v1-port", "-1")
    stack.wait_ready()
    time.sleep(0.5)  # its subscriptions reach the router


def stop_view(stack: Stack) -> None:
    if "viz" in stack.processes and stack.processes["viz"].poll() is None:
        stack.kill("viz", 15)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--n-points", type=int, default=100)
    args = parser.parse_args()
    spec = RunSpec(algorithms=["PO-HU"], trials=1, n_points=args.n_points)
    lane = Lane(Variant.parse("PO-HU"), 0)
    kinematics, contract = FetchKinematics(), Contract()
    plan_ms: dict[str, list[float]] = {c: [] for c in CONDITIONS}
    costs: dict[str, set[float]] = {c: set() for c in CONDITIONS}
    view_cpu: dict[str, list[float]] = {c: [] for c in CONDITIONS}
    port = free_port()
    with (
        tempfile.TemporaryDirectory() as logs,
        local_stack(Path(logs), workers=2) as stack,
    ):
        session = zenoh.open(zenoh_config.config("client", [stack.endpoint]))
        pool = WorkerPool(session, contract, kinematics, local_choice=False)
        assert pool.wait_for(2, 30.0)
        for _ in range(args.rounds):
            for condition in CONDITIONS:
                if condition == "no view":
                    stop_view(stack)
                elif "viz" not in stack.alive():
                    start_view(stack, port)
                attached: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
                if condition == "view, 1 client":
                    attached = clients("stack.foxglove_client", port)
                elif condition == "view, bad clients":
                    attached = clients("stack.bad_clients", port)
                with attached:
                    pid = stack.processes["viz"].pid if "viz" in stack.alive() else None
                    before = cpu_s(pid) if pid else 0.0
                    result = run_batch(
                        session, contract, spec, [lane], "fetch0", uuid.uuid4().hex, pool,
                        kinematics, message_timeout_s=30.0, setup_timeout_s=60.0,
                    )  # fmt: skip
                    steps = len(result.plan_seconds)
                    if pid:
                        view_cpu[condition].append((cpu_s(pid) - before) / steps * 1000)
                plan_ms[condition] += list(result.plan_seconds * 1000)
                costs[condition].add(float(result.cost_total[0]))
        pool.close()
        session.close()
    load = os.getloadavg()
    print(f"{args.rounds} rounds of {args.n_points}-point trials (PO-HU, A), 2 workers; ")
    print(f"load average {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} on {os.cpu_count()} CPUs\n")
    base = np.array(plan_ms["no view"])
    header = "| condition | plan median (ms) | p99 | max | missed | ×median | ×p99 | view CPU/step (ms) | C_total |"  # noqa: E501
    print(header)
    print("|" + "---|" * 9)
    for condition in CONDITIONS:
        ms = np.array(plan_ms[condition])
        missed = int(np.sum(ms > DT_S * 1000))
        cpu = f"{statistics.mean(view_cpu[condition]):.2f}" if view_cpu[condition] else "-"
        (cost,) = costs[condition] if len(costs[condition]) == 1 else (float("nan"),)
        print(
            f"| {condition} | {np.median(ms):.2f} | {np.percentile(ms, 99):.2f} | {ms.max():.2f}"
            f" | {missed} | {np.median(ms) / np.median(base):.2f}"
            f" | {np.percentile(ms, 99) / np.percentile(base, 99):.2f} | {cpu} | {cost:.9g} |"
        )


if __name__ == "__main__":
    main()
