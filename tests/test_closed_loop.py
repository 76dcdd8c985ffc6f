"""Closed-loop trials: exact integration, limits, C_total, determinism, tracking."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.numerics.backends import integrate
from cotransport.numerics.closed_loop import NominalHorizon, run_closed_loop
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import PlannerConfig, Variant
from cotransport.numerics.trajectories import trajectory

DT = 0.1


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


def nominal(kin: FetchKinematics, name: str) -> np.ndarray:
    return trajectory(name, kin.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))).poses


def test_base_integration_is_an_exact_arc(kin: FetchKinematics) -> None:
    """Constant v, η for 20 steps: the base stays on the circle of radius v/η."""
    theta: np.ndarray = np.array([CARRY_POSTURE])
    base: np.ndarray = np.zeros((1, 2))
    u = np.zeros((1, 9))
    u[0, :2] = 0.5, 0.8
    for _ in range(20):
        base, theta, _ = integrate(kin, base, theta, u, DT)
    phi = 0.8 * 2.0
    np.testing.assert_allclose(theta[0, 0], phi)
    radius = 0.5 / 0.8
    np.testing.assert_allclose(base[0], radius * np.array([np.sin(phi), 1 - np.cos(phi)]))


def test_robot_side_limits(kin: FetchKinematics) -> None:
    theta = np.array([CARRY_POSTURE])
    u = np.full((1, 9), 100.0)
    _, theta_next, executed = integrate(kin, np.zeros((1, 2)), theta, u, DT)
    assert np.all(np.abs(executed) <= kin.limits.u_max)
    theta[0, 2] = kin.limits.theta_upper[2] - 1e-3
    _, theta_next, _ = integrate(kin, np.zeros((1, 2)), theta, u, DT)
    assert theta_next[0, 2] == kin.limits.theta_upper[2]


def test_nominal_horizon_is_shifted_by_the_observed_offset(kin: FetchKinematics) -> None:
    r_tilde = nominal(kin, "A")
    source = NominalHorizon(r_tilde, horizon=8)
    observed = np.repeat(r_tilde[None, :11], 2, axis=0)
    observed[1, -1, :3] += [0.1, -0.2, 0.05]
    h = source.horizon(10, observed)
    np.testing.assert_array_equal(h[0], r_tilde[10:19])
    np.testing.assert_allclose(h[1, :, :3] - r_tilde[10:19, :3], [[0.1, -0.2, 0.05]] * 9)
    end = source.horizon(495, np.repeat(r_tilde[None, :496], 2, axis=0))
    np.testing.assert_array_equal(end[0, 4:], np.repeat(r_tilde[-1:], 5, axis=0))


def test_trajectories_are_tracked_without_disturbance(kin: FetchKinematics) -> None:
    """Reachability: with Σ = 0 the robot follows the slalom to a centimetre, the sharp paths
    to their corners, and A at 0.6 m/s to a centimetre RMS: where its elbow straightens, at
    about 10 s, the elbow and forearm rates reach their caps for a second (12.6 cm)."""
    weights = CostWeights.paper(1000, 0.0)
    config = PlannerConfig(weights=weights, variant=Variant.parse("NPO-HU"))
    for name, rms_m, max_m in (
        ("A", 0.015, 0.15),
        ("slalom", 0.002, 0.02),
        ("B", 0.02, 0.2),
        ("meander", 0.02, 0.2),
    ):
        r_tilde = nominal(kin, name)
        rnd = trial_randomness(0, range(1), weights.Sigma, len(r_tilde), 12)
        result = run_closed_loop(kin, config, r_tilde, np.array(CARRY_POSTURE), rnd)
        err = np.linalg.norm(result.ee_poses[0, :, :3] - r_tilde[:, :3], axis=-1)
        assert np.sqrt(np.mean(err**2)) < rms_m, name
        assert err.max() < max_m, name


def test_cost_and_first_principles_bound(kin: FetchKinematics) -> None:
    """E[‖e(t+1)‖²_Q] >= tr(Q_pos Σ): the fresh disturbance cannot be anticipated."""
    weights = CostWeights.paper(1000, 0.4)
    r_tilde = nominal(kin, "A")
    rnd = trial_randomness(3, range(8), weights.Sigma, len(r_tilde), 12)
    res = run_closed_loop(
        kin, PlannerConfig(weights=weights), r_tilde, np.array(CARRY_POSTURE), rnd
    )
    np.testing.assert_allclose(
        res.cost_total, res.tracking_cost + res.input_cost + res.pose_cost, rtol=1e-12
    )
    np.testing.assert_allclose(res.cost_total, res.step_cost.sum(axis=1), rtol=1e-12)
    bound = (len(r_tilde) - 1) * np.trace(weights.Q[:3, :3] @ weights.Sigma)
    assert res.tracking_cost.mean() > 0.95 * bound
    assert res.tracking_cost.mean() < 3.0 * bound  # and the robot does keep up
    assert np.all(res.thetas >= kin.limits.theta_lower)
    assert np.all(res.thetas <= kin.limits.theta_upper)


def test_the_two_accountings(kin: FetchKinematics) -> None:
    """The paper's C_total charges the MPC's input u*(0); ``executed`` charges the command,
    u*(0) + (θ̄ − θ)/τ within the limits. Without pose optimization (θ̄ = θ) they agree
    wherever the limits do not bind; with it, the executed input is Σ‖u‖²_R of the commands
    the robot ran, and ‖u*(0) + Δ/τ‖² = ‖u*(0)‖² + 2 u*(0)·Δ/τ + ‖Δ‖²/τ², so a pose change
    costs about 1/τ² = 100 times its κ charge when charged through R = I."""
    weights = CostWeights.paper(1000, 0.4)
    r_tilde = nominal(kin, "slalom")[:150]  # a pace at which the limits do not bind
    rnd = trial_randomness(1, range(3), weights.Sigma, len(r_tilde), 12)
    start = np.array(CARRY_POSTURE)
    for variant in ("NPO-HU", "PO-HU"):
        config = PlannerConfig(weights=weights, variant=Variant.parse(variant))
        res = run_closed_loop(kin, config, r_tilde, start, rnd)
        np.testing.assert_allclose(
            res.cost_total_executed,
            res.tracking_cost + res.executed_input_cost + res.pose_cost,
            rtol=1e-12,
        )
        ran = np.einsum("lti,lti->l", res.commands, res.commands)  # R = I
        np.testing.assert_allclose(res.executed_input_cost, ran, rtol=1e-12)
        if variant == "NPO-HU":
            assert res.pose_cost.max() == 0.0
            np.testing.assert_allclose(res.cost_total, res.cost_total_executed, rtol=1e-9)
        else:
            # the pose change charged through R is far above its κ charge
            extra = res.executed_input_cost - res.input_cost
            assert np.all(extra > 10 * res.pose_cost)
            assert np.all(res.cost_total < res.cost_total_executed)


def test_without_pose_optimization_a_clipped_command_costs_less_than_the_mpcs(
    kin: FetchKinematics,
) -> None:
    """Where the limits bind (B's sharp turns), the robot runs the MPC's input u*(0) cut to
    its rate limits: the executed accounting charges the smaller command, so it is below the
    paper's even without pose optimization."""
    weights = CostWeights.paper(1000, 0.4)
    r_tilde = nominal(kin, "B")
    rnd = trial_randomness(1, range(2), weights.Sigma, len(r_tilde), 12)
    config = PlannerConfig(weights=weights, variant=Variant.NPO_HU)
    res = run_closed_loop(kin, config, r_tilde, np.array(CARRY_POSTURE), rnd)
    at_cap = np.isclose(np.abs(res.commands), kin.limits.u_max).any(axis=2)  # (lanes, steps)
    assert np.all(np.any(at_cap, axis=1))
    assert np.all(np.abs(res.commands) <= kin.limits.u_max * (1 + 1e-12))
    ran = np.einsum("lti,lti->l", res.commands, res.commands)  # R = I: the commands run
    np.testing.assert_allclose(res.executed_input_cost, ran, rtol=1e-12)
    assert np.all(res.executed_input_cost < res.input_cost)
    assert np.all(res.cost_total_executed < res.cost_total)


def test_deterministic_and_independent_of_batching(kin: FetchKinematics) -> None:
    weights = CostWeights.paper(1000, 0.7)
    r_tilde = nominal(kin, "B")[:120]
    config = PlannerConfig(weights=weights, variant=Variant.parse("PO-HU"))
    start = np.array(CARRY_POSTURE)
    batch = run_closed_loop(
        kin, config, r_tilde, start, trial_randomness(5, range(4), weights.Sigma, 120, 12)
    )
    again = run_closed_loop(
        kin, config, r_tilde, start, trial_randomness(5, range(4), weights.Sigma, 120, 12)
    )
    np.testing.assert_array_equal(batch.cost_total, again.cost_total)
    alone = run_closed_loop(
        kin, config, r_tilde, start, trial_randomness(5, [2], weights.Sigma, 120, 12)
    )
    assert abs(alone.cost_total[0] - batch.cost_total[2]) <= 1e-9 * batch.cost_total[2]
    other_seed = run_closed_loop(
        kin, config, r_tilde, start, trial_randomness(6, [2], weights.Sigma, 120, 12)
    )
    assert other_seed.cost_total[0] != alone.cost_total[0]
