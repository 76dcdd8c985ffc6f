"""A pose worker's footprint per install: start to first answered request, RSS at rest and
under load, the size of what is installed; side by side, medians of several runs.

Each install is ``LABEL=PYTHON`` (that interpreter runs ``-m cotransport.services.pose_worker``),
``LABEL=PYTHON@SRC`` (with ``PYTHONPATH=SRC``: another checkout's code on the same packages)
or ``LABEL=image:IMAGE`` (the pose worker's image under podman on the host's network; its
start then includes the container's). This process, on the source's own install, runs the
router and the planner's side (a real WorkerPool): the first answered request is the pool's
probe of the new worker; the load is 5 s of back-to-back requests of 50 trials x 20
candidates, H = 8. Runs are interleaved, so the machine's load falls on every install alike.

    python scripts/worker_footprint.py base=/tmp/base/bin/python full=.venv/bin/python \\
        slim=image:localhost/cotransport/pose_worker:latest
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from cotransport.apps.stack import free_port
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import Block, ScoreError
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.wire.messages import Contract

LOAD_S = 5.0


def rss_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a process in MiB: now, and the peak so far."""
    fields = dict(
        line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
    )
    return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024)


def installed_mib(spec: str) -> float:
    """Size of the interpreter's site-packages, or of the image (MiB)."""
    if spec.startswith("image:"):
        size = subprocess.run(
            ["podman", "image", "inspect", spec.removeprefix("image:"), "--format", "{{.Size}}"],
            capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
        return int(size) / 2**20
    python = spec.partition("@")[0]
    code = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(subprocess.run([python, "-c", code], capture_output=True, text=True).stdout.strip())
    return sum(f.stat().st_size for f in site.rglob("*") if f.is_file()) / 2**20


def load_block(kin: FetchKinematics) -> Block:
    rng = np.random.default_rng(0)
    theta0 = np.tile(CARRY_POSTURE, (50, 1))
    candidates = theta0[:, None, :] + rng.uniform(-0.05, 0.05, (50, 20, 8))
    base_xy = np.zeros((50, 2))
    r = np.repeat(kin.ee_pose(base_xy, theta0)[:, None, :], 9, axis=1)
    weights = CostWeights(Q=1000 * np.eye(6), R=np.eye(9), Sigma=1e-4 * np.eye(3), kappa=1.0)
    return Block(weights, candidates, base_xy, theta0, r, 0.1, ScoreError.CANDIDATE)


def start_worker(spec: str, worker_id: str, endpoint: str) -> list[str]:
    """The command that starts the worker of an install."""
    if spec.startswith("image:"):
        return [
            "podman", "run", "--rm", "--name", worker_id, "--network", "host",
            "-e", f"COTRANSPORT_ZENOH_CONNECT={endpoint}",
            "-e", f"COTRANSPORT_WORKER_ID={worker_id}",
            spec.removeprefix("image:"),
        ]  # fmt: skip
    argv = ["-m", "cotransport.services.pose_worker", "--id", worker_id, "--connect", endpoint]
    return [spec.partition("@")[0], *argv]


def worker_pid(spec: str, proc: subprocess.Popen[bytes], worker_id: str) -> int:
    if not spec.startswith("image:"):
        return proc.pid
    pid = subprocess.run(
        ["podman", "inspect", worker_id, "--format", "{{.State.Pid}}"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return int(pid)


def one_run(
    session: zenoh.Session, endpoint: str, label: str, spec: str, n: int
) -> dict[str, float]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if "@" in spec and not spec.startswith("image:"):
        env["PYTHONPATH"] = spec.partition("@")[2]
    worker_id = f"{label}-{n}-{os.getpid()}"
    kin = FetchKinematics()
    pool = WorkerPool(
        session, Contract(), kin, deadline_s=5.0, max_deadline_s=10.0, local_choice=False
    )
    started = time.perf_counter()
    proc = subprocess.Popen(
        start_worker(spec, worker_id, endpoint),
        env=env, cwd="/", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        if not pool.wait_for(1, 60.0):
            raise RuntimeError(f"{label}: no answer in 60 s")
        first_s = time.perf_counter() - started
        time.sleep(2.0)
        pid = worker_pid(spec, proc, worker_id)
        rest, _ = rss_mib(pid)
        block, requests = load_block(kin), 0
        end = time.perf_counter() + LOAD_S
        while time.perf_counter() < end:
            (scores,) = pool([block])
            assert scores.origins[int(scores.origin.flat[0])] == worker_id
            requests += 1
        _, peak = rss_mib(pid)
        return {
            "first_answer_s": first_s,
            "rss_rest_mib": rest,
            "rss_load_peak_mib": peak,
            "requests_per_s": requests / LOAD_S,
        }
    finally:
        pool.close()
        proc.terminate()  # podman run passes SIGTERM on to the worker
        proc.wait(30)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("installs", nargs="+", metavar="LABEL=PYTHON[@SRC]")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    installs = dict(item.split("=", 1) for item in args.installs)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "cotransport.apps.router", "--listen", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    figures: dict[str, dict[str, float]] = {}
    try:
        with zenoh.open(zenoh_config.config("client", [endpoint])) as session:
            runs: dict[str, list[dict[str, float]]] = {label: [] for label in installs}
            for n in range(args.runs):
                for label, spec in installs.items():
                    runs[label].append(one_run(session, endpoint, label, spec, n))
        for label, spec in installs.items():
            figures[label] = {
                key: statistics.median(run[key] for run in runs[label]) for key in runs[label][0]
            }
            figures[label]["installed_mib"] = installed_mib(spec)
    finally:
        router.terminate()
        router.wait(20)
    load = os.getloadavg()
    print(f"medians of {args.runs} runs; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    keys = list(next(iter(figures.values())))
    print(f"{'':22s}" + "".join(f"{label:>14s}" for label in figures))
    for key in keys:
        print(f"{key:22s}" + "".join(f"{figures[label][key]:14.2f}" for label in figures))
    if args.json:
        Path(args.json).write_text(json.dumps({"load": load, "figures": figures}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
