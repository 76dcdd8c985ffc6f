"""``cotransport bench-distributed``: the planning step over Zenoh, beside the in-process one.

Starts a Zenoh router and two pose workers as processes on loopback, then measures, on the
same problem: the in-process scoring of N = 12 candidates (H = 8), the same through the
pool with one and with two workers (p50 and p99 of the planner's call), and the candidate
throughput for N = 4096 with one and two workers.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from cotransport.apps.bench import problem
from cotransport.apps.stack import local_stack
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import LocalScorer, ScoreError
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.wire.messages import Contract


def _times_us(call: object, repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        call()  # type: ignore[operator]
        out[i] = time.perf_counter() - t
    return out * 1e6


def run(json_path: Path | None = None, repeats: int = 400) -> dict[str, float]:
    weights = CostWeights.paper(1000, 0.4)
    kin = FetchKinematics()
    local = LocalScorer(kin)
    prob = problem(12, 8, weights)
    theta0 = prob["theta0"][None]
    base, r = prob["base"][None], prob["r"][None]
    rng = np.random.default_rng(0)
    small = np.concatenate(
        [theta0[:, None], theta0[:, None] + rng.uniform(-0.05, 0.05, (1, 11, 8))], axis=1
    )
    big = theta0[:, None] + rng.uniform(-0.05, 0.05, (1, 4096, 8))
    args = (base, theta0, r, 0.1, ScoreError.CANDIDATE)

    def score(scorer: object, candidates: np.ndarray) -> object:
        return scorer(weights, candidates, *args)  # type: ignore[operator]

    with (
        tempfile.TemporaryDirectory() as logs,
        local_stack(Path(logs), workers=2, services=()) as stack,
    ):
        session = zenoh.open(zenoh_config.config("client", [stack.endpoint]))
        pool = WorkerPool(session, Contract(), local, deadline_s=1.0)
        if not pool.wait_for(2, 30.0):
            raise RuntimeError("pose workers did not come up")
        for _ in range(50):  # warm the routes
            score(pool, small)
        inprocess = _times_us(lambda: score(local, small), repeats)
        figures: dict[str, float] = {"inprocess_p50_us": float(np.median(inprocess))}
        throughput = {}
        for n in (1, 2):
            pool.max_workers = n
            times = _times_us(lambda: score(pool, small), repeats)
            assert all(w != "local" for w in pool.last_sources), "a worker missed the deadline"
            figures[f"w{n}_p50_us"] = float(np.median(times))
            figures[f"w{n}_p99_us"] = float(np.percentile(times, 99))
            big_times = _times_us(lambda: score(pool, big), 30)
            throughput[n] = 4096 / (np.median(big_times) * 1e-6)
            figures[f"w{n}_candidates_per_s"] = float(throughput[n])
        figures["throughput_ratio_2w_1w"] = float(throughput[2] / throughput[1])
        local_big = _times_us(lambda: score(local, big), 30)
        figures["inprocess_candidates_per_s"] = float(4096 / (np.median(local_big) * 1e-6))
        pool.close()
        session.close()
    print(
        f"N = 12, H = 8: in process p50 {figures['inprocess_p50_us']:.0f} us; "
        f"1 worker p50 {figures['w1_p50_us']:.0f} us, p99 {figures['w1_p99_us']:.0f} us; "
        f"2 workers p50 {figures['w2_p50_us']:.0f} us, p99 {figures['w2_p99_us']:.0f} us"
    )
    print(
        f"N = 4096: {figures['inprocess_candidates_per_s']:.0f} candidates/s in process, "
        f"{figures['w1_candidates_per_s']:.0f} with 1 worker, "
        f"{figures['w2_candidates_per_s']:.0f} with 2 (ratio 2w/1w "
        f"{figures['throughput_ratio_2w_1w']:.2f})"
    )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(figures, indent=2))
        print(f"wrote {json_path}")
    return figures
