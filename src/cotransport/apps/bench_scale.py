"""``cotransport bench-scale``: an experiment over REST on 1, 2 and 4 small hosts.

Each simulated host (:mod:`~cotransport.apps.hosts`) is a network namespace with a veth link
to this machine's and a CPU quota (0.25 core by default), and runs one pose worker and one
simulator replica (``cotransport-sim --id hN``): the two roles that scale out. This
machine's namespace is the planner's host: the router (on loopback and on each link), the
predictor and the planner API. For each backend and host count, one fixed experiment (one
cell, PO-HU) goes in by ``POST /experiments``; its trial-steps per second, each process's
CPU share of the wall time (1.0 is one core) and Table I's row, checked equal to the same
experiment in process (1e-9), are measured and printed with the scaling table.

Root only (namespaces, quotas); everything it makes is removed when it ends.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cotransport.apps.bench_experiments import _follow, _http
from cotransport.apps.hosts import SimulatedHost, check_can_make_hosts, cpu_seconds, simulated_hosts
from cotransport.apps.stack import Stack, free_port
from cotransport.numerics.planning import Variant
from cotransport.spec import Experiment, RunSpec

#: The experiment of each backend: its points, in :data:`BATCHES` batches of the lanes asked
#: for (by default :data:`LANES_PER_BATCH`, the API's smallest: a unit's 25 trials). Sized
#: for a run of tens of seconds on one host of a quarter core (MuJoCo's step is the heavier
#: one); 8 batches, so that 4 hosts with 2 batches in flight each all have one.
WORKLOADS = {"kinematic": 150, "mujoco": 50}
BATCHES = 8
#: Lanes per batch by default.
LANES_PER_BATCH = 25


def experiment(backend: str, trials: int, points: int) -> dict[str, Any]:
    run = RunSpec(
        algorithms=[Variant.PO_HU], trials=trials, n_points=points, backend=backend, seed=0
    )
    grid = {"trajectory": ["A"], "reference": ["nominal"], "Q": [1000.0], "q": [0.4]}
    return {"grid": grid, "run": run.model_dump(mode="json")}


def experiment_of(body: dict[str, Any]) -> Experiment:
    """The experiment a ``POST /experiments`` body asks for (its ``"table1"`` grid is the
    experiment's default)."""
    grid = body.get("grid")
    return Experiment.model_validate(body if grid != "table1" else {"run": body["run"]})


def trial_steps(body: dict[str, Any]) -> int:
    """Trial-steps of the experiment ``body``: cells × algorithms × trials × steps."""
    experiment = experiment_of(body)
    run = experiment.run
    return len(experiment.cells()) * len(run.algorithms) * run.trials * (run.points() - 1)


def in_process(body: dict[str, Any], out: Path) -> tuple[list[dict[str, Any]], float]:
    """Table I's rows of ``body`` by ``cotransport table1``'s engine, and its trial-steps/s
    on every core of this machine (the reference the hosts are compared with)."""
    from cotransport.apps.experiments import Sweep, run_sweep, summarize

    sweep = Sweep(experiment_of(body), chunk=25)
    started = time.perf_counter()
    rows = summarize(sweep, run_sweep(out, sweep, progress=lambda _: None))
    return rows, trial_steps(body) / (time.perf_counter() - started)


def over_hosts(
    hosts: Sequence[SimulatedHost],
    body: dict[str, Any],
    tmp: Path,
    lanes_per_batch: int = LANES_PER_BATCH,
) -> tuple[dict[str, Any], float, dict[str, float]]:
    """The experiment through a stack whose workers and simulators are on ``hosts``, in
    batches of ``lanes_per_batch`` lanes: its finished body, trial-steps/s, and CPU shares
    by process."""
    port = free_port()
    listen = ["--listen", f"tcp/127.0.0.1:{port}"]
    for host in hosts:
        listen += ["--listen", f"tcp/{host.planner_address}:{port}"]
    stack = Stack(f"tcp/127.0.0.1:{port}", tmp / "logs")
    stack.log_dir.mkdir(parents=True)
    try:
        stack.start("router", "cotransport.apps.router", *listen, connect=False)
        stack.start("predictor", "cotransport.services.predictor")
        for i, host in enumerate(hosts, start=1):
            remote = ["--connect", f"tcp/{host.planner_address}:{port}"]
            stack.start(f"worker-h{i}", "cotransport.services.pose_worker", "--id", f"h{i}",
                        *remote, connect=False, prefix=host.prefix())  # fmt: skip
            stack.start(f"sim-h{i}", "cotransport.services.sim", "--id", f"h{i}",
                        *remote, connect=False, prefix=host.prefix())  # fmt: skip
        stack.wait_ready(120.0)
        api_port = free_port()
        stack.start(
            "planner", "cotransport.services.planner", "serve", "--port", str(api_port),
            "--data-dir", str(tmp / "api"), "--log-level", "warning",
            env={"COTRANSPORT_LANES_PER_BATCH": str(lanes_per_batch),
                 "COTRANSPORT_BATCHES_IN_FLIGHT": "2", "COTRANSPORT_LOCAL_CHOICE": "false"},
        )  # fmt: skip
        base = f"http://127.0.0.1:{api_port}"
        _wait_for(base, "workers", len(hosts))
        _wait_for(base, "sims", len(hosts))
        before = {name: cpu_seconds(p.pid) for name, p in stack.processes.items()}
        started = time.perf_counter()
        made = _http("POST", f"{base}/experiments", body)
        done = _follow(f"{base}/experiments/{made['id']}", started)
        wall = time.perf_counter() - started
        shares = {
            name: (cpu_seconds(p.pid) - before[name]) / wall for name, p in stack.processes.items()
        }
    finally:
        stack.stop()
    if done["state"] != "finished":
        raise RuntimeError(f"the experiment ended {done['state']}: {done.get('error')}")
    return done, trial_steps(body) / wall, shares


def _wait_for(base: str, what: str, count: int, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if _http("GET", f"{base}/{what}")["count"] >= count:
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"fewer than {count} {what} came up")


def same_rows(got: list[dict[str, Any]], expected: list[dict[str, Any]]) -> bool:
    return all(
        abs(mine[key] - theirs[key]) <= 1e-9 * max(abs(theirs[key]), 1e-12)
        for mine, theirs in zip(got, expected, strict=True)
        for key in ("mean", "std", "median")
    ) and len(got) == len(expected)


def run(
    json_path: Path | None = None,
    host_counts: Sequence[int] = (1, 2, 4),
    backends: Sequence[str] = ("kinematic", "mujoco"),
    cores: float = 0.25,
    delay_ms: float = 0.5,
    scale: float = 1.0,
    lanes_per_batch: int = LANES_PER_BATCH,
) -> dict[str, Any]:
    """Every figure of the module docstring; prints them, writes ``json_path``.

    Args:
        scale: Multiplies each workload's trials (0.25: a quick look).
        lanes_per_batch: The lanes of a batch: the planner's cost per trial-step falls as
            they grow (its per-step work is shared by more lanes), and so does the number
            of batches a workload of :data:`BATCHES` × this × ``scale`` trials makes.
    """
    check_can_make_hosts()
    figures: dict[str, Any] = {
        "hosts": list(host_counts), "cores_per_host": cores,
        "lanes_per_batch": lanes_per_batch, "trial_steps_per_s": {},
        "inprocess_trial_steps_per_s": {}, "cpu_shares": {}, "equal_to_inprocess": True,
    }  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for backend in backends:
            points = WORKLOADS[backend]
            trials = max(lanes_per_batch, round(BATCHES * lanes_per_batch * scale))
            body = experiment(backend, trials, points)
            expected, inprocess = in_process(body, Path(tmp) / f"{backend}-inprocess")
            figures["inprocess_trial_steps_per_s"][backend] = inprocess
            print(
                f"{backend}: PO-HU on A_N, {trials} trials x {points} points in batches of "
                f"{lanes_per_batch}; in process on "
                f"{os.cpu_count()} cores: {inprocess:,.0f} trial-steps/s"
            )
            rates: dict[str, float] = {}
            for n in host_counts:
                with simulated_hosts(n, cores, delay_ms) as hosts:
                    figures["link_delay_ms"] = hosts[0].delay_ms
                    done, rate, shares = over_hosts(
                        hosts, body, Path(tmp) / f"{backend}-{n}", lanes_per_batch
                    )
                equal = same_rows(done["table"], expected)
                figures["equal_to_inprocess"] &= equal
                rates[str(n)] = rate
                figures["cpu_shares"][f"{backend}_{n}"] = shares
                busiest = ", ".join(
                    f"{k} {v:.2f}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1])[:6]
                )
                print(
                    f"  {n} host(s): {rate:,.0f} trial-steps/s, x{rate / rates['1']:.2f} of one "
                    f"host, {'equal' if equal else 'NOT EQUAL'} to in process; CPU {busiest}"
                )
            figures["trial_steps_per_s"][backend] = rates
            for n in (2, 4):
                if "1" in rates and str(n) in rates:
                    figures[f"efficiency_{n}_{backend}"] = rates[str(n)] / rates["1"] / n
    kin = figures["trial_steps_per_s"].get("kinematic", {})
    for n in (2, 4):
        if "1" in kin and str(n) in kin:
            figures[f"efficiency_{n}"] = kin[str(n)] / kin["1"] / n
    figures["load_average_1min"] = os.getloadavg()[0]
    print(_table(figures, backends, host_counts))
    if figures.get("link_delay_ms") == 0.0 and delay_ms > 0:
        print(
            f"note: this kernel has no netem (CONFIG_NET_SCH_NETEM): the links ran without "
            f"the {delay_ms} ms delay asked for"
        )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(figures, indent=2))
        print(f"wrote {json_path}")
    return figures


def table1(
    trials: int, host_count: int = 4, cores: float = 0.25, delay_ms: float = 0.5
) -> dict[str, Any]:
    """Table I's whole grid at ``trials`` trials under MuJoCo: over REST with the workers
    and simulators on ``host_count`` simulated hosts, beside ``cotransport table1``'s
    engine in process on every core of this machine; wall times, the rows checked equal."""
    check_can_make_hosts()
    run = RunSpec(algorithms=list(Variant), trials=trials, seed=0, backend="mujoco")
    body = {"grid": "table1", "run": run.model_dump(mode="json")}
    out: dict[str, Any] = {"table1_trials": trials, "hosts": host_count, "cores_per_host": cores}
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        expected, _ = in_process(body, Path(tmp) / "inprocess")
        out["table1_inprocess_s"] = time.perf_counter() - started
        print(f"Table I, MuJoCo, {trials} trials, in process: {out['table1_inprocess_s']:.0f} s")
        with simulated_hosts(host_count, cores, delay_ms) as hosts:
            started = time.perf_counter()
            done, _, shares = over_hosts(hosts, body, Path(tmp) / "rest")
            out["table1_rest_s"] = time.perf_counter() - started
    out["equal_to_inprocess"] = same_rows(done["table"], expected)
    out["cpu_shares"] = shares
    print(
        f"  over REST on {host_count} hosts of {cores} core: {out['table1_rest_s']:.0f} s, "
        f"{'the same rows' if out['equal_to_inprocess'] else 'ROWS DIFFER'}"
    )
    return out


def _table(figures: dict[str, Any], backends: Sequence[str], counts: Sequence[int]) -> str:
    lines = ["", "| backend | hosts | trial-steps/s | x of 1 host | efficiency |"]
    lines.append("|---|---|---|---|---|")
    for backend in backends:
        rates = figures["trial_steps_per_s"][backend]
        for n in counts:
            ratio = rates[str(n)] / rates[str(counts[0])]
            lines.append(
                f"| {backend} | {n} | {rates[str(n)]:,.0f} | {ratio:.2f} | {ratio / n:.2f} |"
            )
    return "\n".join(lines)
