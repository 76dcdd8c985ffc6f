"""What the Fetch's actuators cost, and what the planner's compensation gives back.

For trajectories A and B (nominal reference, Q = 1000·I, q = 0.4, the paper's random
candidates), PO-HU and NPO-HU, paired trials: C_total (the paper's accounting) and the EE's
RMS distance to the handle, with ideal actuators, with the Fetch's (``--actuators fetch``)
and the planner blind to them (``compensation`` false: it only keeps its commands
feasible), and with the compensation. A control with no disturbance (q = 0) tells what is
lost to the actuators themselves and what to the human's moves during the latency, which
no planner can know. Prints a markdown table (docs/results.md, "Actuators").
Run: ``.venv/bin/python scripts/actuator_study.py [--trials 30]`` (about 4 min here).
"""

from __future__ import annotations

import argparse

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.spec import RunSpec

SETTINGS = (("ideal", "ideal", True), ("fetch, blind", "fetch", False), ("fetch", "fetch", True))


def ee_rms_cm(result: ClosedLoopResult) -> np.ndarray:
    """Per trial: RMS over the run of the EE's distance to the handle (cm)."""
    gap = result.ee_poses[:, 1:, :3] - result.references[:, 1:, :3]
    return 100.0 * np.sqrt((gap**2).sum(axis=-1).mean(axis=-1))


def mean_ci(values: np.ndarray) -> str:
    half = 1.96 * values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0.0
    return f"{values.mean():,.1f} ± {half:,.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=30)
    args = parser.parse_args()
    kin, trials = FetchKinematics(), range(args.trials)
    print(f"{args.trials} paired trials per cell; C_total mean ± 95 % CI; EE RMS in cm\n")
    print("| trajectory | q | algorithm | actuators | C_total | ÷ ideal | EE RMS | fetch − blind |")
    print("|---|---|---|---|---|---|---|---|")
    for trajectory, q in (("A", 0.4), ("B", 0.4), ("A", 0.0)):
        for variant in (Variant.PO_HU, Variant.NPO_HU):
            costs: dict[str, np.ndarray] = {}
            for label, actuators, compensation in SETTINGS:
                spec = RunSpec(
                    trajectory=trajectory, q=q, actuators=actuators, compensation=compensation,
                    sampling="random", trials=args.trials,
                )  # fmt: skip
                result = run_trials(spec, variant, trials, kinematics=kin)
                costs[label] = result.cost_total
                ratio = result.cost_total.mean() / costs["ideal"].mean()
                paired = ""
                if label == "fetch":
                    paired = mean_ci(costs["fetch"] - costs["fetch, blind"])
                print(
                    f"| {trajectory} | {q} | {variant.value} | {label} | "
                    f"{mean_ci(result.cost_total)} | {ratio:.2f} | "
                    f"{ee_rms_cm(result).mean():.2f} | {paired} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
