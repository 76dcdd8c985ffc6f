"""``cotransport bench-experiments``: experiments through the services beside in process.

Measured side by side in one run, on one workload (the paper's proposed algorithm on its
A_N cell: PO-HU, trajectory A, nominal reference, H = 8, Q = 1000·I₆, q = 0.4, 12
candidates, 500 steps):

* trial-steps per second in process, on every core (the Table I engine: chunks of trials
  in a process pool);
* trial-steps per second through a local stack (router, sim, predictor, two pose workers)
  with one and with two workers asked, at the best of a few concurrencies (lanes per batch
  × batches in flight), routed through the router and peer to peer;
* the planning step of a single robot with two workers live (p50, p99), routed and peer to
  peer: as the pool chooses (the step is scored in the planner when that is faster than a
  worker's round trip) and with every step sent to a worker, with the default design and
  with the named look-ahead;
* where the CPU goes while the stack runs an experiment: each process's share of the
  wall time (1.0 is one core), which is what bounds 2 workers / 1 worker on few cores.

Every figure is a median of ``repeats`` measurements. The stack's numbers are checked equal
to the in-process ones before they count.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
import urllib.request
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from cotransport.apps.experiments import run_trials
from cotransport.apps.stack import PEER_LISTEN, Stack, free_port, local_stack
from cotransport.numerics.candidates import DesignName
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec
from cotransport.wire.messages import Contract

#: The workload: PO-HU on A_N, Q = 1000·I₆, q = 0.4, the paper's settings otherwise.
WORKLOAD = RunSpec(algorithms=[Variant.PO_HU])
#: (lanes per batch, batches in flight) tried through the stack; the best one counts.
CONCURRENCIES = ((200, 2), (400, 2), (200, 4))


def _chunk(args: tuple[RunSpec, range]) -> int:
    spec, trials = args
    result = run_trials(spec, Variant.PO_HU, trials)
    return int(result.step_cost.size)


def in_process(spec: RunSpec, trials: int, jobs: int, chunk: int = 25) -> float:
    """Trial-steps per second of ``trials`` trials in process on ``jobs`` cores."""
    work = [(spec, range(i, min(i + chunk, trials))) for i in range(0, trials, chunk)]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(_chunk, work[:jobs]))  # warm: imports, the model, the kernels
        started = time.perf_counter()
        steps = sum(pool.map(_chunk, work))
    return steps / (time.perf_counter() - started)


class Planner:
    """This process's planner on a stack: its session and pool."""

    def __init__(self, stack: Stack, workers: int) -> None:
        listen = [PEER_LISTEN] if stack.mode == "peer" else []
        conf = zenoh_config.config(stack.mode, [stack.endpoint], listen)
        self.session = zenoh.open(conf)
        self.contract = Contract()
        self.kinematics = FetchKinematics()
        self.pool = WorkerPool(self.session, self.contract, self.kinematics)
        if not self.pool.wait_for(workers, 60.0):
            raise RuntimeError("the pose workers did not come up")

    def batches(
        self, spec: RunSpec, trials: Sequence[range], in_flight: int
    ) -> tuple[float, dict[int, float]]:
        """Run one batch per trial range, ``in_flight`` at once; trial-steps per second and
        every trial's C_total."""
        robots = [f"bench-{uuid.uuid4().hex[:6]}-{i}" for i in range(in_flight)]
        costs: dict[int, float] = {}
        steps = 0
        todo = list(trials)
        lock = threading.Lock()

        def drive(robot: str) -> None:
            nonlocal steps
            while True:
                with lock:
                    if not todo:
                        return
                    chosen = todo.pop(0)
                lanes = [Lane(Variant.PO_HU, k) for k in chosen]
                result = run_batch(
                    self.session, self.contract, spec, lanes, robot, uuid.uuid4().hex,
                    self.pool, self.kinematics, message_timeout_s=60.0,
                )  # fmt: skip
                with lock:
                    costs.update(zip(chosen, result.cost_total.tolist(), strict=True))
                    steps += result.step_cost.size

        threads = [threading.Thread(target=drive, args=(r,)) for r in robots]
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        return steps / (time.perf_counter() - started), costs

    def single_robot_steps_us(self, spec: RunSpec, local_choice: bool) -> np.ndarray:
        """Planning times of every step of one robot's run (µs)."""
        self.pool.local_choice = local_choice
        result = run_batch(
            self.session, self.contract, spec, [Lane(Variant.PO_HU, 0)], "bench-single",
            uuid.uuid4().hex, self.pool, self.kinematics,
        )  # fmt: skip
        return result.plan_seconds * 1e6

    def close(self) -> None:
        self.pool.close()
        self.session.close()


class CpuShares:
    """CPU time of the stack's processes and this one (the planner) from now on."""

    def __init__(self, stack: Stack) -> None:
        self.pids = {name: proc.pid for name, proc in stack.processes.items()}
        self.started = time.perf_counter()
        self.before = self._now()

    def _now(self) -> dict[str, float]:
        out = {"planner": time.process_time()}
        tick = os.sysconf("SC_CLK_TCK")
        for name, pid in self.pids.items():
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[name] = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        return out

    def shares(self) -> dict[str, float]:
        """Each process's CPU seconds over the wall seconds since the start."""
        wall = time.perf_counter() - self.started
        return {n: (t - self.before[n]) / wall for n, t in self._now().items()}


def _median(values: Sequence[float]) -> float:
    return float(np.median(values))


def stack_figures(
    mode: str,
    spec: RunSpec,
    expected: Callable[[int], float],
    repeats: int,
    progress: Callable[[str], None],
) -> dict[str, Any]:
    """Throughput with 1 and 2 workers at the best concurrency, each on a fresh local stack
    (with that many workers) whose services run in ``mode``; the single robot on the
    2-worker stack."""
    out: dict[str, Any] = {}
    for workers in (2, 1):
        with (
            tempfile.TemporaryDirectory() as logs,
            local_stack(Path(logs), workers=workers, mode=mode) as stack,
        ):
            planner = Planner(stack, workers)
            try:
                if workers == 2:
                    out |= single_robot_figures(mode, planner, spec, repeats, progress)
                best = 0.0
                for lanes, in_flight in CONCURRENCIES:
                    trials = [range(i * lanes, (i + 1) * lanes) for i in range(in_flight)]
                    rates, shares = [], []
                    for _ in range(repeats):
                        cpu = CpuShares(stack)
                        rate, costs = planner.batches(spec, trials, in_flight)
                        shares.append(cpu.shares())
                        for k in (0, lanes * in_flight - 1):
                            assert abs(costs[k] - expected(k)) <= 1e-9 * expected(k), k
                        rates.append(rate)
                    rate = _median(rates)
                    cpu_share = {n: _median([s[n] for s in shares]) for n in shares[0]}
                    progress(
                        f"  {mode}, {workers} worker(s), {in_flight} x {lanes} lanes: "
                        f"{rate:,.0f} trial-steps/s; CPU "
                        + ", ".join(f"{n} {v:.2f}" for n, v in cpu_share.items())
                    )
                    if rate > best:
                        best = rate
                        out[f"best_concurrency_w{workers}"] = [lanes, in_flight]
                        out[f"cpu_share_w{workers}"] = cpu_share
                out[f"stack_trial_steps_per_s_w{workers}"] = best
            finally:
                planner.close()
    return out


def single_robot_figures(
    mode: str, planner: Planner, spec: RunSpec, repeats: int, progress: Callable[[str], None]
) -> dict[str, float]:
    """One robot's planning step, as the pool chooses and with every step to a worker: with
    the run's design, and with the named look-ahead (whose tree goes to the workers a level
    at a time)."""
    out = {}
    for design, suffix in ((spec.design, ""), (DesignName.LOOKAHEAD, "_lookahead")):
        run = spec.model_copy(update={"design": design})
        for label, choice in (("", True), ("_workers_only", False)):
            single = np.concatenate(
                [planner.single_robot_steps_us(run, choice) for _ in range(repeats)]
            )
            p50, p99 = np.percentile(single, 50), np.percentile(single, 99)
            out[f"single_robot_w2{suffix}{label}_p50_us"] = float(p50)
            out[f"single_robot_w2{suffix}{label}_p99_us"] = float(p99)
            how = "pool's choice" if choice else "every step to a worker"
            progress(
                f"  {mode}: single robot ({run.design_name}), 2 workers live, {how}: step "
                f"p50 {p50:.0f}, p99 {p99:.0f} us"
            )
    planner.pool.local_choice = True
    return out


def run(json_path: Path | None = None, repeats: int = 3, n_points: int = 500) -> dict[str, Any]:
    """Every figure of the module docstring; prints them and ratios, writes ``json_path``."""
    spec = WORKLOAD.model_copy(update={"n_points": n_points})
    jobs = os.cpu_count() or 1
    print(f"workload: PO-HU on A_N, {n_points} points, 12 candidates, H = 8; {jobs} cores")
    kin = FetchKinematics()
    reference: dict[int, float] = {}

    def expected(trial: int) -> float:
        if trial not in reference:
            reference[trial] = float(
                run_trials(spec, Variant.PO_HU, [trial], kinematics=kin).cost_total[0]
            )
        return reference[trial]

    inprocess = _median([in_process(spec, 200, jobs) for _ in range(repeats)])
    print(f"  in process, {jobs} processes: {inprocess:,.0f} trial-steps/s")
    figures: dict[str, Any] = {"inprocess_trial_steps_per_s": inprocess}
    by_mode = {
        mode: stack_figures(mode, spec, expected, repeats, print) for mode in ("client", "peer")
    }
    best_mode = max(by_mode, key=lambda m: by_mode[m]["stack_trial_steps_per_s_w2"])
    figures.update(by_mode[best_mode])
    figures["mode"] = best_mode
    for mode, values in by_mode.items():
        figures |= {f"{mode}_{k}": v for k, v in values.items()}
    best = max(figures["stack_trial_steps_per_s_w1"], figures["stack_trial_steps_per_s_w2"])
    figures["ratio_stack_vs_inprocess"] = best / inprocess
    figures["throughput_ratio_2w_1w"] = (
        figures["stack_trial_steps_per_s_w2"] / figures["stack_trial_steps_per_s_w1"]
    )
    figures["load_average_1min"] = os.getloadavg()[0]
    print(
        f"best through the stack ({best_mode}): {best:,.0f} trial-steps/s, "
        f"{figures['ratio_stack_vs_inprocess']:.2f} of in process; 2 workers / 1 worker "
        f"{figures['throughput_ratio_2w_1w']:.2f}; single robot p50 "
        f"{figures['single_robot_w2_p50_us']:.0f} us, p99 "
        f"{figures['single_robot_w2_p99_us']:.0f} us (every step to a worker: p50 "
        f"{figures['single_robot_w2_workers_only_p50_us']:.0f} us, p99 "
        f"{figures['single_robot_w2_workers_only_p99_us']:.0f} us)"
    )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(figures, indent=2))
        print(f"wrote {json_path}")
    return figures


def table1_over_rest(
    trials: int, lanes_per_batch: int = 400, batches_in_flight: int = 2
) -> dict[str, Any]:
    """The whole Table I grid at ``trials`` trials: ``POST /experiments`` on a local stack
    (router, sim, predictor, two workers, the planner API) beside ``cotransport table1``'s
    engine in process on every core; wall times, and the rows checked equal (1e-9)."""
    from cotransport.apps.experiments import Sweep, run_sweep, summarize
    from cotransport.spec import Experiment

    run = RunSpec(algorithms=list(Variant), trials=trials, seed=0)  # Table I's four
    body = {"grid": "table1", "run": run.model_dump(mode="json")}
    out: dict[str, Any] = {"table1_trials": trials}
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        sweep = Sweep(Experiment(run=run), chunk=25)  # Table I's grid
        expected = summarize(sweep, run_sweep(Path(tmp) / "inprocess", sweep, progress=print))
        out["table1_inprocess_s"] = time.perf_counter() - started
        print(f"  Table I in process: {out['table1_inprocess_s']:.0f} s")
        with local_stack(Path(tmp) / "logs", workers=2) as stack:
            port = free_port()
            stack.start(
                "planner", "cotransport.services.planner", "serve", "--port", str(port),
                "--data-dir", str(Path(tmp) / "api"), "--log-level", "warning",
                env={"COTRANSPORT_LANES_PER_BATCH": str(lanes_per_batch),
                     "COTRANSPORT_BATCHES_IN_FLIGHT": str(batches_in_flight)},
            )  # fmt: skip
            base = f"http://127.0.0.1:{port}"
            _wait_workers(base, 2)
            started = time.perf_counter()
            made = _http("POST", f"{base}/experiments", body)
            done = _follow(f"{base}/experiments/{made['id']}", started)
            out["table1_rest_s"] = time.perf_counter() - started
    if done["state"] != "finished":
        raise RuntimeError(f"the experiment ended {done['state']}: {done.get('error')}")
    for mine, theirs in zip(done["table"], expected, strict=True):
        for key in ("mean", "std", "ci95"):
            assert abs(mine[key] - theirs[key]) <= 1e-9 * abs(theirs[key]), (mine, key)
    out["table1_rest_vs_inprocess"] = out["table1_inprocess_s"] / out["table1_rest_s"]
    print(
        f"  Table I over REST: {out['table1_rest_s']:.0f} s "
        f"({out['table1_rest_vs_inprocess']:.2f} of in process's speed), the same rows"
    )
    return out


def _http(method: str, url: str, body: Any = None) -> Any:
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(
        url, data=data, method=method, headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


def _wait_workers(base: str, workers: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if _http("GET", f"{base}/workers")["count"] >= workers:
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise TimeoutError("the API or its workers did not come up")


def _follow(url: str, started: float) -> Any:
    """Poll an experiment until it ends, printing its progress every 10 %."""
    shown = -1
    while True:
        body = _http("GET", url)
        progress = body["progress"]
        tenth = 10 * progress["steps_done"] // max(progress["steps_total"], 1)
        if tenth != shown:
            shown = tenth
            print(f"    {10 * tenth:3d} % after {time.perf_counter() - started:.0f} s")
        if body["state"] in ("finished", "failed", "cancelled"):
            return body
        time.sleep(1.0)
