"""What the Fetch's actuators cost, and what the planner's compensation gives back.

For trajectories A and B (nominal reference, Q = 1000·I, q = 0.4, the paper's random
candidates), PO-HU and NPO-HU, paired trials: C_total (the paper's accounting) and the EE's
RMS distance to the handle, with ideal actuators, with the Fetch's (``--actuators fetch``)
and the planner blind to them (``compensation`` false: it only keeps its commands
feasible), and with the compensation. A control with no disturbance (q = 0) tells what is
lost to the actuators themselves and what to the human's moves during the latency, which
no planner can know. With ``--parts``, PO-HU on A (or ``--trajectory``) with each part of
the Fetch's model alone instead: what each costs. Prints markdown tables (docs/results.md,
"Actuators").
Run: ``.venv/bin/python scripts/actuator_study.py [--trials 30] [--parts]
[--trajectories A,B]`` (4 min, 2 min).
"""

from __future__ import annotations

import argparse

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.apps.options import add_trajectory_pair
from cotransport.numerics.actuators import FETCH
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.spec import RunSpec

SETTINGS = (("ideal", "ideal", True), ("fetch, blind", "fetch", False), ("fetch", "fetch", True))
#: The Fetch's model part by part (numerics/actuators.py, FETCH).
PARTS = {
    "wheels and speed caps": {"wheel_speed": FETCH.wheel_speed, "speed": list(FETCH.speed)},
    "accelerations": {"acceleration": list(FETCH.acceleration)},
    "latency (1 period)": {"latency_steps": FETCH.latency_steps},
    "lag (50 ms)": {"lag_s": FETCH.lag_s},
    "all (fetch)": "fetch",
}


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
    parser.add_argument("--parts", action="store_true", help="each part of the model alone")
    parser.add_argument("--trajectory", default="A", help="the trajectory of --parts")
    add_trajectory_pair(parser)
    args = parser.parse_args()
    kin, trials = FetchKinematics(), range(args.trials)
    if args.parts:
        parts(kin, trials, args.trajectory)
        return
    print(f"{args.trials} paired trials per cell; C_total mean ± 95 % CI; EE RMS in cm\n")
    print("| trajectory | q | algorithm | actuators | C_total | ÷ ideal | EE RMS | fetch − blind |")
    print("|---|---|---|---|---|---|---|---|")
    smooth, sharp = args.trajectories
    for trajectory, q in ((smooth, 0.4), (sharp, 0.4), (smooth, 0.0)):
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


def parts(kin: FetchKinematics, trials: range, trajectory: str) -> None:
    print(f"PO-HU on {trajectory}, q = 0.4, {len(trials)} paired trials; C_total mean ± 95 % CI\n")
    print("| part | blind | compensated | ÷ ideal (compensated) |")
    print("|---|---|---|---|")
    ideal = run_trials(
        RunSpec(trajectory=trajectory, sampling="random"), Variant.PO_HU, trials, kinematics=kin
    )
    print(f"| none (ideal) | {mean_ci(ideal.cost_total)} | | 1.00 |", flush=True)
    for name, actuators in PARTS.items():
        costs = [
            run_trials(
                RunSpec(
                    trajectory=trajectory, sampling="random", actuators=actuators, compensation=c
                ),
                Variant.PO_HU, trials, kinematics=kin,
            ).cost_total
            for c in (False, True)
        ]  # fmt: skip
        ratio = costs[1].mean() / ideal.cost_total.mean()
        print(f"| {name} | {mean_ci(costs[0])} | {mean_ci(costs[1])} | {ratio:.2f} |", flush=True)


if __name__ == "__main__":
    main()
