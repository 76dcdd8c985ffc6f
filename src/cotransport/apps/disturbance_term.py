"""Can PO-HU and PO-NHU choose differently? The disturbance term across a step's candidates.

PO-HU scores a candidate by J*(Σ), PO-NHU by J*(0); the difference is the disturbance term
Σ_k tr(S P(k+1)) (S = DΣDᵀ; P does not depend on Σ, so nothing else differs). Where its
spread across a step's candidates is small beside the spread of J* itself, both pick the
same pose. Measured along PO-HU trials with a nominal reference, every few steps.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cotransport.apps.experiments import run_trials
from cotransport.numerics.closed_loop import NominalHorizon
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Planner, Variant, score_candidates
from cotransport.spec import Reference, RunSpec


def replayable(spec: RunSpec) -> bool:
    """Whether :func:`disturbance_spread` replays what the planner of ``spec`` scored."""
    return (
        spec.reference is Reference.NOMINAL and spec.actuator_model().ideal and spec.candidates >= 2
    )


class Spread(NamedTuple):
    term: float  # median over (trial, step) of the term's spread (max − min) across candidates
    total: float  # the same for J* itself
    differ: int  # (trial, step) pairs where PO-HU and PO-NHU would choose differently
    pairs: int  # (trial, step) pairs looked at

    def __str__(self) -> str:
        share = f" ({100 * self.term / self.total:.2f} %)" if self.total > 0 else ""
        return (
            f"across a step's candidates the disturbance term spreads by {self.term:.4f} against "
            f"{self.total:.3f} for J*{share}; PO-HU and PO-NHU choose differently at "
            f"{self.differ} of {self.pairs} (trial, step) pairs"
        )


def disturbance_spread(
    spec: RunSpec, trials: int, every: int = 5, kinematics: FetchKinematics | None = None
) -> Spread:
    """The spread along ``trials`` PO-HU trials of ``spec``, at every ``every``-th step.

    Raises:
        ValueError: not a setting where the replay scores what the planner scored: the
            nominal reference (the horizon is replayed, not predicted again), ideal
            actuators (with others the planner plans from a predicted state) and at least
            2 candidates.
    """
    if not replayable(spec):
        raise ValueError("the spread is replayed with the nominal reference, ideal actuators")
    kin = kinematics or FetchKinematics()
    config = spec.planner_config(Variant.PO_HU)
    weights = config.weights
    result = run_trials(spec, Variant.PO_HU, range(trials), kinematics=kin)
    r_tilde = spec.nominal(kin)
    source = NominalHorizon(r_tilde, spec.horizon_steps)
    noise = trial_randomness(
        spec.seed, range(trials), spec.human_sigma(), len(r_tilde), spec.candidates
    ).candidate_noise
    planner = Planner(kin, config)
    term, total, differ = [], [], 0
    steps = range(0, len(r_tilde) - 1, every)
    for t in steps:
        theta0, base = result.thetas[:, t], result.bases[:, t]
        horizon = source.horizon(t, result.references[:, : t + 1])
        candidates = planner.candidate_set(theta0, noise[:, t])
        with_sigma, without = (
            score_candidates(
                kin, w, candidates, base, theta0, horizon, config.dt_s, config.score_error
            ).cost
            for w in (weights, weights.without_uncertainty())
        )
        term.append(np.ptp(with_sigma - without, axis=1))
        total.append(np.ptp(with_sigma, axis=1))
        differ += int(np.sum(with_sigma.argmin(axis=1) != without.argmin(axis=1)))
    return Spread(
        float(np.median(np.concatenate(term))),
        float(np.median(np.concatenate(total))),
        differ,
        len(steps) * trials,
    )
