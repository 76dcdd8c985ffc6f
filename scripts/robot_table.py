"""The method on other robots: Table I's PO-HU, NPO-HU and PO-NHU on A and B, robot by robot.

In process, kinematic backend, nominal r̃, the run's defaults (Q = 1000·I, q = 0.4, seed 0)
with ``--design`` (``nullspace`` by default: the figures in docs/results.md), the same
trials (the same human paths, the same candidate draws) on every robot: C_total's mean and
95 % CI half-width, the share of steps with a joint at a position limit, and the smallest
singular value of J at the carry posture.
``--breakdown`` prints instead, per cell and robot, the tracking and MPC input costs' means,
the median over trials and every 10th step of the smallest singular value of B's position
rows over the arm, and the share of commands at a speed limit, entry by entry of u.
``--grid``: Table I's nominal cells, Q ∈ {1000, 500} × q ∈ {0.4, 0.7}, instead of
Q = 1000, q = 0.4 alone.
Run: ``.venv/bin/python scripts/robot_table.py [--trials 100] [--robots fetch,tiago]
[--breakdown] [--grid]`` (a minute for 100 trials on two robots, four with --grid).
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.kinematics import RobotKinematics
from cotransport.numerics.planning import Variant
from cotransport.numerics.robots import robot
from cotransport.spec import RunSpec

VARIANTS = (Variant.PO_HU, Variant.NPO_HU, Variant.PO_NHU)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--robots", default="fetch,tiago")
    parser.add_argument("--trajectories", default="A,B")
    parser.add_argument("--breakdown", action="store_true")
    parser.add_argument("--grid", action="store_true", help="Table I's Q × q cells (nominal)")
    parser.add_argument(
        "--design", default="nullspace", help="candidate design (the figures in docs/results.md: "
        "nullspace, the runs' default when they were measured)",
    )  # fmt: skip
    args = parser.parse_args()
    robots = {name: RobotKinematics(robot(name)) for name in args.robots.split(",")}
    if args.breakdown:
        breakdown(robots, args.trajectories.split(","), args.trials, args.design)
        return
    print("| robot | carry posture: EE (m) | σ_min(J) |")
    print("|---|---|---|")
    for name, kin in robots.items():
        theta = kin.carry_posture
        ee = kin.ee_pose(np.zeros(2), theta)[:3]
        sigma = np.linalg.svd(
            kin.evaluate(theta, 1.0).B[:, kin.translation_inputs :], compute_uv=False
        )[-1]
        print(f"| {name} | {ee[0]:.3f} ahead, {ee[2]:.3f} high | {sigma:.3f} |")
    print()
    columns = " | ".join(f"{name} C_total (at a limit)" for name in robots)
    print(f"| trajectory | Q | q | algorithm | {columns} |")
    print("|---|---|---|---|" + "---|" * len(robots))
    cells = [(Q, q) for Q in (1000.0, 500.0) for q in (0.4, 0.7)] if args.grid else [(1000.0, 0.4)]
    for trajectory, (Q, q), variant in itertools.product(
        args.trajectories.split(","), cells, VARIANTS
    ):
        spec = RunSpec(
            trajectory=trajectory, trials=args.trials, algorithms=[variant], Q=Q, q=q,
            design=args.design,
        )  # fmt: skip
        results = []
        for kin in robots.values():
            result = run_trials(spec, variant, range(args.trials), kinematics=kin)
            costs = result.cost_total
            half = 1.96 * costs.std(ddof=1) / np.sqrt(len(costs)) if len(costs) > 1 else 0
            limit = kin.limits.at_position_limit(result.thetas).mean()
            results.append(f"{costs.mean():,.0f} ± {half:,.0f} ({limit:.1%})")
        row = " | ".join(results)
        print(f"| {trajectory} | {Q:.0f} | {q} | {variant.value} | {row} |", flush=True)


def breakdown(
    robots: dict[str, RobotKinematics], trajectories: list[str], trials: int, design: str
) -> None:
    for trajectory in trajectories:
        for variant in VARIANTS[:2]:
            spec = RunSpec(
                trajectory=trajectory, trials=trials, algorithms=[variant], design=design
            )
            for name, kin in robots.items():
                result = run_trials(spec, variant, range(trials), kinematics=kin)
                at_speed = np.abs(result.commands) >= kin.limits.u_max * (1 - 1e-9)
                B = kin.evaluate(result.thetas[:, ::10], 1.0).B[..., :3, kin.translation_inputs :]
                sigma = np.median(np.linalg.svd(B, compute_uv=False)[..., -1])
                shares = np.round(at_speed.mean(axis=(0, 1)), 3)
                print(
                    f"{trajectory} {variant.value} {name}: tracking "
                    f"{result.tracking_cost.mean():.0f}, input {result.input_cost.mean():.0f}, "
                    f"σ_min {sigma:.3f}, at a speed limit {shares}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
