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
  peer.

Every figure is a median of ``repeats`` measurements. The stack's numbers are checked equal
to the in-process ones before they count.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from cotransport.apps.experiments import run_trials
from cotransport.apps.stack import PEER_LISTEN, Stack, local_stack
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
CONCURRENCIES = ((100, 2), (200, 2), (400, 1), (400, 2))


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

    def __init__(self, stack: Stack) -> None:
        listen = [PEER_LISTEN] if stack.mode == "peer" else []
        conf = zenoh_config.config(stack.mode, [stack.endpoint], listen)
        self.session = zenoh.open(conf)
        self.contract = Contract()
        self.kinematics = FetchKinematics()
        self.pool = WorkerPool(self.session, self.contract, self.kinematics)
        if not self.pool.wait_for(2, 60.0):
            raise RuntimeError("the pose workers did not come up")

    def batches(
        self, spec: RunSpec, trials: Sequence[range], in_flight: int
    ) -> tuple[float, dict[int, float]]:
        """Run one batch per trial range, ``in_flight`` at once; trial-steps per second and
        every trial's C_total."""
        robots = [f"bench-{uuid.uuid4().hex[:6]}-{i}" for i in range(in_flight)]
        costs: dict[int, float] = {}
        steps = [0]
        todo = list(trials)
        lock = threading.Lock()

        def drive(robot: str) -> None:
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
                    steps[0] += result.step_cost.size

        threads = [threading.Thread(target=drive, args=(r,)) for r in robots]
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        return steps[0] / (time.perf_counter() - started), costs

    def single_robot_steps_us(self, spec: RunSpec) -> np.ndarray:
        """Planning times of every step of one robot's run (µs)."""
        result = run_batch(
            self.session, self.contract, spec, [Lane(Variant.PO_HU, 0)], "bench-single",
            uuid.uuid4().hex, self.pool, self.kinematics,
        )  # fmt: skip
        return result.plan_seconds * 1e6

    def close(self) -> None:
        self.pool.close()
        self.session.close()


def _median(values: Sequence[float]) -> float:
    return float(np.median(values))


def stack_figures(
    mode: str,
    spec: RunSpec,
    expected: Callable[[int], float],
    repeats: int,
    progress: Callable[[str], None],
) -> dict[str, float]:
    """Throughput with 1 and 2 workers at the best concurrency, and the single robot, on a
    fresh local stack whose services run in ``mode``."""
    out: dict[str, float] = {}
    with (
        tempfile.TemporaryDirectory() as logs,
        local_stack(Path(logs), workers=2, mode=mode) as stack,
    ):
        planner = Planner(stack)
        try:
            single = np.concatenate([planner.single_robot_steps_us(spec) for _ in range(repeats)])
            out["single_robot_w2_p50_us"] = float(np.percentile(single, 50))
            out["single_robot_w2_p99_us"] = float(np.percentile(single, 99))
            p50, p99 = out["single_robot_w2_p50_us"], out["single_robot_w2_p99_us"]
            progress(
                f"  {mode}: single robot, 2 workers live: step p50 {p50:.0f}, p99 {p99:.0f} us"
            )
            for workers in (1, 2):
                planner.pool.max_workers = workers
                best = 0.0
                for lanes, in_flight in CONCURRENCIES:
                    trials = [range(i * lanes, (i + 1) * lanes) for i in range(in_flight)]
                    rates = []
                    for _ in range(repeats):
                        rate, costs = planner.batches(spec, trials, in_flight)
                        for k in (0, lanes * in_flight - 1):
                            assert abs(costs[k] - expected(k)) <= 1e-9 * expected(k), k
                        rates.append(rate)
                    rate = _median(rates)
                    progress(
                        f"  {mode}, {workers} worker(s), {in_flight} x {lanes} lanes: "
                        f"{rate:,.0f} trial-steps/s"
                    )
                    if rate > best:
                        best = rate
                        out[f"best_concurrency_w{workers}"] = float(lanes * in_flight)
                out[f"stack_trial_steps_per_s_w{workers}"] = best
        finally:
            planner.close()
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
        f"{figures['single_robot_w2_p99_us']:.0f} us"
    )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(figures, indent=2))
        print(f"wrote {json_path}")
    return figures
