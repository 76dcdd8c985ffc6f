"""Candidate designs (numerics/candidates.py) from first principles: rings in the null space
of J at their radius, the count spread over the parts, the radii's adaptation, the margin
inside the position limits and the ranking's charge in it."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import ParameterError
from cotransport.numerics.candidates import (
    DEFAULT_DESIGN,
    DESIGNS,
    Adapt,
    CandidateDesign,
    DesignName,
    Part,
    Sampling,
)
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import Planner, PlannerConfig, Variant
from cotransport.spec import Experiment, RunSpec

RADII = (0.01, 0.02, 0.05, 0.1)


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


def planner(kin: FetchKinematics, design: CandidateDesign, n: int = 12) -> Planner:
    return Planner(kin, PlannerConfig(CostWeights.paper(1000, 0.4), n_candidates=n, design=design))


def poses(trials: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array(CARRY_POSTURE) + rng.normal(0.0, 0.1, (trials, 8))


def test_rings_keep_the_ee_and_lie_at_their_radii(kin: FetchKinematics) -> None:
    design = CandidateDesign(tuple(Part(Sampling.RING, r) for r in RADII))
    assert design.counts(11) == [3, 3, 2, 3]  # 11 samples over 4 equal weights
    theta0 = poses(5)
    noise = np.random.default_rng(1).uniform(-1.0, 1.0, (5, 11, 8))
    null = planner(kin, design)._null_space(theta0)
    offsets = design.offsets(noise, null, np.ones(5))
    J = kin.evaluate(theta0, 1.0).B[..., 1:]  # (5, 6, 8): ∂(EE pose)/∂θ
    np.testing.assert_allclose(np.einsum("tij,tnj->tni", J, offsets), 0.0, atol=1e-12)
    norms = np.linalg.norm(offsets, axis=-1)
    start = 0
    for radius, count in zip(RADII, design.counts(11), strict=True):
        ring = offsets[:, start : start + count]
        np.testing.assert_allclose(norms[:, start : start + count], radius, rtol=1e-12)
        # evenly spaced: neighbours 360°/count apart
        cos = np.einsum("tni,tni->tn", ring, np.roll(ring, -1, axis=1)) / radius**2
        np.testing.assert_allclose(cos, np.cos(2 * np.pi / count), atol=1e-12)
        start += count


def test_radii_scale_with_the_error_up_to_the_cap() -> None:
    design = CandidateDesign((Part(Sampling.RING, 0.02),), adapt=Adapt.ERROR, max_scale=5.0)
    error = np.array([0.0, 0.02, 0.05, 1.0])
    np.testing.assert_allclose(design.scale(error, np.zeros(4)), [1.0, 1.0, 2.5, 5.0])
    turn = CandidateDesign((Part(Sampling.RING, 0.02),), adapt=Adapt.TURN, turn_rad=0.5)
    np.testing.assert_allclose(turn.scale(np.zeros(3), np.array([0.0, 0.5, 10.0])), [1, 2, 4])


def test_the_margin_is_never_entered_deeper(kin: FetchKinematics) -> None:
    margin = 0.3
    design = CandidateDesign(tuple(Part(Sampling.RING, r) for r in (0.1, 0.5)), margin_rad=margin)
    lower, upper = kin.limits.theta_lower, kin.limits.theta_upper
    bounded = np.flatnonzero(np.isfinite(lower))
    theta0 = poses(40, seed=2)
    j = bounded[0]
    theta0[:10, j] = lower[j] + np.linspace(0.0, 2 * margin, 10)  # in the band, and out
    theta0[10:20, bounded[-1]] = upper[bounded[-1]] - np.linspace(0.0, 2 * margin, 10)
    noise = np.random.default_rng(3).uniform(-1.0, 1.0, (40, 11, 8))
    candidates = planner(kin, design).candidate_set(theta0, noise)
    room = np.minimum(candidates - lower, upper - candidates)  # (40, 12, 8), inf unbounded
    room0 = np.minimum(theta0 - lower, upper - theta0)[:, None]
    # a candidate is out of the band, or no deeper in it than θ₀
    assert np.all((room >= margin - 1e-12) | (room >= room0 - 1e-12))
    unclipped = planner(kin, CandidateDesign(design.parts)).candidate_set(theta0, noise)
    assert np.any(unclipped != candidates)  # the margin had something to stop


def test_the_charge_near_the_limits(kin: FetchKinematics) -> None:
    design = CandidateDesign((Part(Sampling.RING, 0.05),), margin_rad=0.4, limit_weight=2.0)
    lower, upper = kin.limits.theta_lower, kin.limits.theta_upper
    j = int(np.flatnonzero(np.isfinite(lower))[0])
    bounded = np.isfinite(lower) & np.isfinite(upper)
    theta = np.zeros((3, len(lower)))
    theta[:, bounded] = 0.5 * (lower[bounded] + upper[bounded])  # mid-range: no charge
    theta[1, j] = lower[j] + 0.1  # 3/4 of the way into the band
    theta[2, j] = upper[j]  # at the limit
    expected = [0.0, 2.0 * 0.75**2, 2.0 * 1.0]
    np.testing.assert_allclose(design.limit_cost(theta, lower, upper), expected, atol=1e-12)
    with pytest.raises(ParameterError, match="margin_rad"):
        CandidateDesign((Part(Sampling.RING, 0.05),), limit_weight=1.0)


def test_the_ranking_takes_the_charge(kin: FetchKinematics) -> None:
    design = CandidateDesign(
        tuple(Part(Sampling.RING, r) for r in RADII), margin_rad=0.6, limit_weight=1e6
    )
    theta0 = poses(6, seed=4)
    lower = kin.limits.theta_lower
    j = int(np.flatnonzero(np.isfinite(lower))[0])
    theta0[:, j] = lower[j] + 0.3  # inside the band: every move towards the limit is charged
    rng = np.random.default_rng(5)
    noise = rng.uniform(-1.0, 1.0, (6, 11, 8))
    here = kin.ee_pose(np.zeros((6, 2)), theta0)
    r = np.repeat(here[:, None], 9, axis=1) + rng.normal(0.0, 0.02, (6, 1, 6))
    p = planner(kin, design)
    plan = p.plan(np.zeros((6, 2)), theta0, r, noise, 0)
    charged = plan.costs + design.limit_cost(plan.candidates, lower, kin.limits.theta_upper)
    np.testing.assert_array_equal(plan.best, charged.argmin(axis=1))
    assert np.all(plan.candidates[np.arange(6), plan.best, j] >= theta0[:, j] - 1e-12)


def test_the_named_designs(kin: FetchKinematics) -> None:
    paper = DESIGNS[DesignName.PAPER]
    assert paper == CandidateDesign.single(Sampling.RANDOM, 0.05)
    assert paper.legacy is Sampling.RANDOM  # drawn as before, to the bit
    assert paper.lookahead == 1
    assert DESIGNS[DesignName.NULLSPACE].legacy is Sampling.NULLSPACE
    # the paper's Θ: θ₀, then every coordinate moved by ρ·U(−1, 1), within the limits
    theta0 = poses(7, seed=6)
    noise = np.random.default_rng(7).uniform(-1.0, 1.0, (7, 11, 8))
    got = planner(kin, paper).candidate_set(theta0, noise)
    np.testing.assert_array_equal(got[:, 0], theta0)
    np.testing.assert_array_equal(got[:, 1:], kin.limits.clip_theta(theta0[:, None] + 0.05 * noise))
    # Table I's run is the paper's design; a run that names none takes the default
    table1 = Experiment.model_validate({"run": {"trials": 2}}).run
    assert table1.planner_config(Variant.PO_HU).design == paper
    assert RunSpec().planner_config(Variant.PO_HU).design == DESIGNS[DEFAULT_DESIGN]
    for name in DesignName:  # the named designs are greedy but one, guarded over sequences
        assert DESIGNS[name].lookahead == (3 if name is DesignName.LOOKAHEAD else 1)
    guarded, ahead = DESIGNS[DesignName.GUARDED], DESIGNS[DesignName.LOOKAHEAD]
    assert (ahead.parts, ahead.margin_rad, ahead.limit_weight, ahead.beam) == (
        guarded.parts, guarded.margin_rad, guarded.limit_weight, 4
    )  # fmt: skip
    assert RunSpec(design="lookahead").reference_steps == RunSpec().horizon_steps + 2
