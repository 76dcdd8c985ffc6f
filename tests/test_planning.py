"""Algorithm 1: candidate sets, scoring, selection and the command."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import GimbalLockError, ParameterError, UnknownNameError
from cotransport.numerics.candidates import Sampling
from cotransport.numerics.dare import CostWeights, pose_change_cost, solve_dare
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import (
    Planner,
    PlannerConfig,
    ScoreError,
    Variant,
    score_candidates,
)
from cotransport.numerics.pose import pose_error
from cotransport.numerics.trajectories import trajectory_a

DT = 0.1
H = 8


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


@pytest.fixture(scope="module")
def weights() -> CostWeights:
    return CostWeights.paper(1000, 0.4)


def setup_state(kin: FetchKinematics, trials: int = 3) -> tuple[np.ndarray, ...]:
    """Trials near the carry posture, a little off the reference of trajectory A."""
    rng = np.random.default_rng(0)
    theta0 = np.array(CARRY_POSTURE) + rng.normal(0, 0.1, (trials, 8))
    base = rng.normal(0, 0.2, (trials, 2))
    traj = trajectory_a(kin.ee_pose(np.zeros(2), np.array(CARRY_POSTURE)))
    r_h = np.stack([traj.poses[40 : 40 + H + 1]] * trials)
    r_h[:, :, :3] += rng.normal(0, 0.02, (trials, 1, 3))
    noise = rng.uniform(-1, 1, (trials, 11, 8))
    return base, theta0, r_h, noise


def test_candidate_set(kin: FetchKinematics, weights: CostWeights) -> None:
    planner = Planner(kin, PlannerConfig(weights=weights, radius_rad=0.05))
    _, theta0, _, noise = setup_state(kin)
    theta0[0, 2] = kin.limits.theta_upper[2] - 0.01  # shoulder lift near its limit
    cands = planner.candidate_set(theta0, noise)
    assert cands.shape == (3, 12, 8)
    np.testing.assert_array_equal(cands[:, 0], theta0)
    assert np.all(np.abs(cands - theta0[:, None]) <= 0.05 + 1e-15)
    assert np.all(cands >= kin.limits.theta_lower)
    assert np.all(cands <= kin.limits.theta_upper)
    assert cands[0, :, 2].max() <= kin.limits.theta_upper[2]


def test_null_space_candidates_keep_the_ee_pose(kin: FetchKinematics, weights: CostWeights) -> None:
    _, theta0, _, noise = setup_state(kin)
    moves = {}
    for sampling in Sampling:
        planner = Planner(kin, PlannerConfig(weights=weights, radius_rad=0.02, sampling=sampling))
        cands = planner.candidate_set(theta0, noise)
        ee = kin.ee_pose(np.zeros((3, 12, 2)), cands)
        step = np.linalg.norm(cands[:, 1:] - theta0[:, None], axis=-1)
        shift = np.linalg.norm(pose_error(ee[:, 1:], ee[:, :1]), axis=-1)
        moves[sampling] = (shift, step)
    shift, step = moves[Sampling.NULLSPACE]
    np.testing.assert_allclose(step, moves[Sampling.RANDOM][1])  # same step sizes
    assert np.all(shift < 2.0 * step**2)  # second order only
    random_shift = moves[Sampling.RANDOM][0]
    assert np.median(random_shift) > 20 * np.median(shift)


def test_fused_scoring_equals_composed_public_functions(
    kin: FetchKinematics, weights: CostWeights
) -> None:
    base, theta0, r_h, noise = setup_state(kin)
    planner = Planner(kin, PlannerConfig(weights=weights))
    cands = planner.candidate_set(theta0, noise)
    for score_error in ScoreError:
        scores = score_candidates(kin, weights, cands, base, theta0, r_h, DT, score_error)
        ev = kin.evaluate(cands, DT)
        ee = ev.ee_pose_xi.copy()
        ee[..., :2] += base[:, None]
        if score_error is ScoreError.CURRENT:
            ee = np.repeat(ee[:, :1], 12, axis=1)
        e0 = pose_error(ee, r_h[:, None, 0])
        c_H = pose_change_cost(cands, theta0[:, None], weights.kappa)
        ref = solve_dare(ev.B, r_h[:, None], e0, weights, c_H)
        np.testing.assert_allclose(scores.cost, ref.cost, rtol=1e-12)
        np.testing.assert_allclose(scores.u0, ref.u0, rtol=1e-10, atol=1e-12)


def test_plan_selects_the_cheapest_and_fuses_the_pose_change(
    kin: FetchKinematics, weights: CostWeights
) -> None:
    base, theta0, r_h, noise = setup_state(kin)
    planner = Planner(kin, PlannerConfig(weights=weights))
    plan = planner.plan(base, theta0, r_h, noise, step=0)
    rows = np.arange(3)
    np.testing.assert_array_equal(plan.best, np.argmin(plan.costs, axis=1))
    np.testing.assert_array_equal(plan.theta_bar, plan.candidates[rows, plan.best])
    scores = score_candidates(kin, weights, plan.candidates, base, theta0, r_h, DT)
    expected = scores.u0[rows, plan.best]
    expected[:, 1:] += (plan.theta_bar - theta0) / DT
    np.testing.assert_allclose(plan.u, kin.limits.clip_command(expected, theta0, DT))
    assert np.all(np.abs(plan.u) <= kin.limits.u_max)


def test_variants(kin: FetchKinematics, weights: CostWeights) -> None:
    base, theta0, r_h, noise = setup_state(kin)
    npo = Planner(kin, PlannerConfig(weights=weights, variant=Variant.parse("NPO-HU")))
    assert npo.plan(base, theta0, r_h, noise, 0).candidates.shape[1] == 1
    ppo = PlannerConfig(weights=weights, variant=Variant.PPO_HU, period=5)
    assert [ppo.optimizes_at(k) for k in range(6)] == [True, False, False, False, False, True]
    po = Planner(kin, PlannerConfig(weights=weights, variant=Variant.parse("PO-HU"))).plan(
        base, theta0, r_h, noise, 3
    )
    nhu = Planner(kin, PlannerConfig(weights=weights, variant=Variant.parse("PO-NHU"))).plan(
        base, theta0, r_h, noise, 3
    )
    blind = score_candidates(
        kin, weights.without_uncertainty(), po.candidates, base, theta0, r_h, DT
    )
    np.testing.assert_array_equal(nhu.costs, blind.cost)
    assert np.all(nhu.costs < po.costs)  # the trace terms are gone


def test_command_respects_position_limits(kin: FetchKinematics, weights: CostWeights) -> None:
    base, theta0, r_h, noise = setup_state(kin, trials=1)
    theta0[0, 4] = kin.limits.theta_upper[4]  # elbow at its upper limit
    r_h[0, :, 0] += 0.5  # the reference runs away: the planner wants to stretch
    plan = Planner(kin, PlannerConfig(weights=weights)).plan(base, theta0, r_h, noise, 0)
    assert theta0[0, 4] + DT * plan.u[0, 5] <= kin.limits.theta_upper[4] + 1e-12  # u[1 + i]


def test_gimbal_lock(kin: FetchKinematics, weights: CostWeights) -> None:
    base, _, r_h, noise = setup_state(kin, trials=1)
    locked = np.array([[0.0, 0.0, -0.6, 0.0, 1.6, 0.0, np.pi / 2 - 1.0, 0.0]])
    planner = Planner(kin, PlannerConfig(weights=weights))
    with pytest.raises(GimbalLockError):
        planner.plan(base, locked, r_h, noise, 0)
    # a candidate at gimbal lock is refused, not chosen
    theta0 = locked.copy()
    theta0[0, 6] -= 0.05
    cands = np.stack([theta0, locked])[None, :, 0]
    scores = score_candidates(kin, weights, cands, base, theta0, r_h, DT)
    assert np.isfinite(scores.cost[0, 0])
    assert np.isinf(scores.cost[0, 1])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"variant": "PO"}, "variant"),
        ({"sampling": "grid"}, "sampling"),
        ({"score_error": "x"}, "score_error"),
        ({"horizon": 0}, "horizon"),
        ({"n_candidates": 0}, "n_candidates"),
        ({"radius_rad": -0.1}, "radius_rad"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"period": 1.5}, "period"),
    ],
)
def test_bad_config_is_named(weights: CostWeights, kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ParameterError) as info:
        PlannerConfig(weights=weights, **kwargs)  # type: ignore[arg-type]
    assert info.value.name == name


def test_unknown_variant_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match="'PO-HU', 'pPO-HU', 'NPO-HU', 'PO-NHU'"):
        Variant.parse("POHU")
