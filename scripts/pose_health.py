"""Does the robot without pose optimization end in a bad pose? Fig. 4's claim, measured.

The paper: towards the end of A_N "the costs associated with NPO-HU explode because the
robot admits a bad pose and can hardly reach and track the remaining trajectory". Along
A_N (Q = 1000·I, q = 0.4, the paper's random candidates), for NPO-HU and PO-HU on the same
humans, this prints per fifth of the run: the mean cost of a step, the share of steps with a
joint at a position limit, and the median over trials of the smallest singular value of
B(θ)'s position rows (how well the EE can still be moved; 0 is a singular pose); then how far
the two end apart in θ.
Run: ``.venv/bin/python scripts/pose_health.py [--trials 20] [--trajectory A]`` (a minute).
"""

from __future__ import annotations

import argparse

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.numerics.trajectories import DT_S
from cotransport.spec import RunSpec

FIFTHS = 5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--trajectory", default="A")
    args = parser.parse_args()
    kin = FetchKinematics()
    spec = RunSpec(trajectory=args.trajectory, sampling="random", trials=args.trials)
    print(f"{args.trajectory}_N, Q = 1000·I, q = 0.4, {args.trials} paired trials, per fifth")
    ends = {}
    for variant in (Variant.NPO_HU, Variant.PO_HU):
        result = run_trials(spec, variant, range(args.trials), kinematics=kin)
        thetas = result.thetas[:, 1:]  # the pose after each step
        at_limit = kin.limits.at_position_limit(thetas)
        B = kin.evaluate(thetas, DT_S).B  # B = τ·J: EE motion over a period per unit input
        sigma_min = np.linalg.svd(B[..., :3, :], compute_uv=False)[..., -1] / DT_S
        fifths = np.array_split(np.arange(thetas.shape[1]), FIFTHS)
        cost = " ".join(f"{result.step_cost[:, f].mean():7.2f}" for f in fifths)
        limit = " ".join(f"{100 * at_limit[:, f].mean():5.1f}%" for f in fifths)
        sigma = " ".join(f"{np.median(sigma_min[:, f]):5.3f}" for f in fifths)
        print(f"  {variant.value:7s} cost per step {cost}")
        print(f"  {'':7s} at a joint limit {limit}")
        print(f"  {'':7s} σ_min of B's position rows (m/s per unit input) {sigma}")
        ends[variant] = result.thetas[:, -1]
    apart = np.linalg.norm(ends[Variant.PO_HU] - ends[Variant.NPO_HU], axis=-1)
    print(f"  final poses apart, ‖θ_PO-HU − θ_NPO-HU‖: median {np.median(apart):.3f} rad")


if __name__ == "__main__":
    main()
