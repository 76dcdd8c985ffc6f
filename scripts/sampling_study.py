"""Does null-space sampling beat the paper's random sampling, and at which radius?

PO-HU with random and null-space candidates at several sampling radii, against NPO-HU on
the same humans (paired), trajectories A and B, Q = 1000·I, q = 0.4, H = 8, nominal r̃.
Run: ``.venv/bin/python scripts/sampling_study.py [--trials 40] [--trajectories A,B]``
(about 2 minutes).
"""

from __future__ import annotations

import argparse

import numpy as np

from cotransport.apps.options import add_trajectory_pair
from cotransport.numerics.candidates import Sampling
from cotransport.numerics.closed_loop import run_closed_loop
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import PlannerConfig, Variant
from cotransport.numerics.trajectories import trajectory

RADII = (0.01, 0.02, 0.05, 0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    add_trajectory_pair(parser)
    args = parser.parse_args()
    kin = FetchKinematics()
    theta0 = np.array(CARRY_POSTURE)
    start = kin.ee_pose(np.zeros(2), theta0)
    weights = CostWeights.paper(1000, 0.4)
    n = args.trials
    print(f"PO-HU minus NPO-HU, C_total, mean ± 95 % CI over {n} paired trials (median)")
    for name in args.trajectories:
        r_tilde = trajectory(name, start).poses
        rnd = trial_randomness(args.seed, range(n), weights.Sigma, len(r_tilde), 12)
        base = run_closed_loop(
            kin, PlannerConfig(weights=weights, variant=Variant.NPO_HU), r_tilde, theta0, rnd
        ).cost_total
        print(f"{name}: NPO-HU median {np.median(base):.0f}")
        for sampling in Sampling:
            for radius in RADII:
                config = PlannerConfig(weights=weights, radius_rad=radius, sampling=sampling)
                cost = run_closed_loop(kin, config, r_tilde, theta0, rnd).cost_total
                d = cost - base
                ci = 1.96 * d.std(ddof=1) / np.sqrt(n)
                print(
                    f"  {sampling.value:9s} ρ = {radius:4.2f}: {d.mean():+7.0f} ± {ci:4.0f}"
                    f"  (median {np.median(cost):.0f})",
                    flush=True,
                )


if __name__ == "__main__":
    main()
