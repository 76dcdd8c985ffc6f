"""Can PO-HU and PO-NHU choose differently? The disturbance term across a step's candidates.

PO-HU scores a candidate by J*(Σ), PO-NHU by J*(0); the difference is the disturbance term
Σ_k tr(S P(k+1)) (S = DΣDᵀ; P does not depend on Σ, so nothing else differs). Where its
spread across a step's candidates is small beside the spread of J* itself, both pick the
same pose. Along PO-HU trials (Q = 1000·I, q = 0.4, nominal r̃), at every 5th step, this
prints the median over steps of both spreads and how often the two choose differently, for
the paper's random candidates (ρ = 0.05) and null-space ones (ρ = 0.02).
Run: ``.venv/bin/python scripts/disturbance_spread.py [--trials 5] [--trajectories A,B]``
(under a minute).
"""

from __future__ import annotations

import argparse

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.closed_loop import NominalHorizon
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Planner, Variant, score_candidates
from cotransport.spec import RunSpec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument(
        "--trajectories",
        default="A,B",
        help="the smooth and the sharp trajectory (slalom,meander: the first A and B)",
    )
    args = parser.parse_args()
    kin = FetchKinematics()
    print("median over steps: spread (max − min) across the 12 candidates of a step")
    for trajectory in args.trajectories.split(","):
        for sampling in ("random", "nullspace"):
            spec = RunSpec(trajectory=trajectory, sampling=sampling, trials=args.trials)
            config = spec.planner_config(Variant.PO_HU)
            weights = config.weights
            result = run_trials(spec, Variant.PO_HU, range(args.trials), kinematics=kin)
            r_tilde = spec.nominal(kin)
            source = NominalHorizon(r_tilde, spec.horizon_steps)
            noise = trial_randomness(
                spec.seed, range(args.trials), spec.human_sigma(), len(r_tilde), 12
            ).candidate_noise
            planner = Planner(kin, config)
            term, total, differ = [], [], 0
            steps = range(0, len(r_tilde) - 1, 5)
            for t in steps:
                theta0, base = result.thetas[:, t], result.bases[:, t]
                horizon = source.horizon(t, result.references[:, : t + 1])
                candidates = planner.candidate_set(theta0, noise[:, t])
                scored = [
                    score_candidates(
                        kin, w, candidates, base, theta0, horizon, config.dt_s, config.score_error
                    ).cost
                    for w in (weights, weights.without_uncertainty())
                ]
                with_sigma, without = scored
                term.append(np.ptp(with_sigma - without, axis=1))
                total.append(np.ptp(with_sigma, axis=1))
                differ += int(np.sum(with_sigma.argmin(axis=1) != without.argmin(axis=1)))
            spread, whole = np.median(np.concatenate(term)), np.median(np.concatenate(total))
            print(
                f"  {trajectory}, {sampling:9s}: tr(S P) term {spread:8.4f}, "
                f"J* {whole:9.3f} (ratio {spread / whole:.2e}); "
                f"PO-HU and PO-NHU choose differently at {differ} of "
                f"{len(steps) * args.trials} steps of the {args.trials} trials"
            )


if __name__ == "__main__":
    main()
