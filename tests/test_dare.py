"""Theorem 1 checked against first principles: least squares, Monte Carlo, batching."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import ParameterError
from cotransport.numerics.dare import (
    CostWeights,
    D,
    dare_reference,
    reference_steps,
    solve_dare,
)
from cotransport.numerics.kinematics import FetchKinematics

DT = 0.1


@pytest.fixture(scope="module")
def problem() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A realistic candidate: B of the Fetch at a random pose, a curved reference."""
    rng = np.random.default_rng(7)
    theta = np.array([0.3, 0.1, -0.5, 0.4, 1.4, -0.3, -0.8, 0.2]) + rng.normal(0, 0.05, 8)
    B = FetchKinematics().evaluate_checked(theta, DT).B
    H = 8
    t = np.arange(H + 1) * DT
    r_tilde = np.column_stack([0.2 * t, 0.1 * np.sin(t), 0.9 + 0.02 * t, 0 * t, 0.01 * t, 0.3 * t])
    e0 = rng.normal(0, 0.05, 6)
    return B, r_tilde, e0


def brute_force_cost(
    B: np.ndarray, r_tilde: np.ndarray, e0: np.ndarray, Q: np.ndarray, R: np.ndarray, c_H: float
) -> float:
    """min over stacked u(0..H-1) of Σ‖e(k)‖²_Q + Σ‖u‖²_R, by linear least squares."""
    H = r_tilde.shape[0] - 1
    d = reference_steps(r_tilde)
    # e(k) = e0 + Σ_{j<k} d(j) + B Σ_{j<k} u(j) = a(k) + L(k) z
    a = np.array([e0 + d[:k].sum(axis=0) for k in range(H + 1)])  # (H+1, 6)
    L = np.zeros((H + 1, 6, H, 9))
    for k in range(H + 1):
        for j in range(k):
            L[k, :, j, :] = B
    Qh = np.linalg.cholesky(Q).T
    Rh = np.linalg.cholesky(R).T
    rows_e = np.einsum("ab,kbjc->kajc", Qh, L).reshape((H + 1) * 6, H * 9)
    rhs_e = -(a @ Qh.T).reshape(-1)
    rows_u = np.kron(np.eye(H), Rh)
    A = np.vstack([rows_e, rows_u])
    b = np.concatenate([rhs_e, np.zeros(H * 9)])
    z, *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(np.sum((A @ z - b) ** 2) + c_H)


def test_zero_sigma_equals_least_squares(problem: tuple[np.ndarray, ...]) -> None:
    B, r_tilde, e0 = problem
    weights = CostWeights(Q=1000 * np.eye(6), R=np.eye(9), Sigma=np.zeros((3, 3)), kappa=1.0)
    expected = brute_force_cost(B, r_tilde, e0, weights.Q, weights.R, c_H=0.37)
    got = solve_dare(B, r_tilde, e0, weights, terminal_cost=0.37).cost
    assert got == pytest.approx(expected, rel=1e-9)
    assert dare_reference(B, r_tilde, e0, weights, 0.37).cost == pytest.approx(expected, rel=1e-9)


def test_zero_sigma_general_weights(problem: tuple[np.ndarray, ...]) -> None:
    """Non-diagonal Q (PSD, singular) and R: the 6x6 Woodbury form must still hold."""
    B, r_tilde, e0 = problem
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 4))
    Q = 300 * A @ A.T  # rank 4
    Rf = rng.normal(size=(9, 9))
    R = Rf @ Rf.T + 0.5 * np.eye(9)
    weights = CostWeights(Q=Q, R=R, Sigma=np.zeros((3, 3)))
    expected = brute_force_cost(B, r_tilde, e0, Q, R, c_H=0.0)
    assert solve_dare(B, r_tilde, e0, weights).cost == pytest.approx(expected, rel=1e-9)


def test_singular_input_matrix(problem: tuple[np.ndarray, ...]) -> None:
    """An arm singularity: B loses rank (here the yaw row), the recursion must still hold."""
    B, r_tilde, e0 = problem
    B = B.copy()
    B[5] = 0.0
    weights = CostWeights(Q=1000 * np.eye(6), R=np.eye(9), Sigma=np.zeros((3, 3)))
    expected = brute_force_cost(B, r_tilde, e0, weights.Q, weights.R, c_H=0.0)
    assert solve_dare(B, r_tilde, e0, weights).cost == pytest.approx(expected, rel=1e-9)


def test_expected_cost_matches_monte_carlo(problem: tuple[np.ndarray, ...]) -> None:
    """Closed-loop expected cost of the policy u*(k) = −K e − k under ϖ ~ N(0, Σ)."""
    B, r_tilde, e0 = problem
    weights = CostWeights.paper(Q_scale=1000, q=0.4)
    sol = dare_reference(B, r_tilde, e0, weights, terminal_cost=0.0)
    rng = np.random.default_rng(11)
    n = 40_000
    H = r_tilde.shape[0] - 1
    d = reference_steps(r_tilde)
    chol = np.linalg.cholesky(weights.Sigma)
    e = np.tile(e0, (n, 1))
    total = np.einsum("ni,ij,nj->n", e, weights.Q, e)
    for k in range(H):
        u = -e @ sol.K[k].T - sol.k[k]
        w = rng.standard_normal((n, 3)) @ chol.T
        e = e + u @ B.T + d[k] - w @ D.T
        total += np.einsum("ni,ij,nj->n", u, weights.R, u)
        total += np.einsum("ni,ij,nj->n", e, weights.Q, e)
    mean, se = total.mean(), total.std(ddof=1) / np.sqrt(n)
    assert abs(sol.cost - mean) < 3 * se
    # the disturbance matters here: the Σ = 0 value lies far outside the confidence band
    nominal = dare_reference(B, r_tilde, e0, weights.without_uncertainty()).cost
    assert abs(nominal - mean) > 10 * se


def test_kernel_equals_reference(problem: tuple[np.ndarray, ...]) -> None:
    B, r_tilde, e0 = problem
    weights = CostWeights.paper(Q_scale=500, q=0.7)
    ref = dare_reference(B, r_tilde, e0, weights, terminal_cost=0.2)
    sol = solve_dare(B, r_tilde, e0, weights, terminal_cost=0.2)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-12)
    np.testing.assert_allclose(sol.u0, ref.u0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.P0, ref.P[0], rtol=1e-11)
    np.testing.assert_allclose(sol.p0, ref.p[0], rtol=1e-10, atol=1e-10)


def test_batched_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(5)
    kin = FetchKinematics()
    trials, N, H = 3, 12, 5
    theta = rng.normal(0, 0.4, (trials, N, 8))
    B = kin.evaluate(theta, DT).B
    r_tilde = rng.normal(0, 0.1, (trials, 1, H + 1, 6)).cumsum(axis=2)
    e0 = rng.normal(0, 0.05, (trials, N, 6))
    c_H = rng.uniform(0, 0.1, (trials, N))
    weights = CostWeights.paper(Q_scale=1000, q=0.4)
    batched = solve_dare(B, r_tilde, e0, weights, c_H)
    for i in range(trials):
        for j in range(N):
            single = solve_dare(B[i, j], r_tilde[i, 0], e0[i, j], weights, c_H[i, j])
            assert abs(batched.cost[i, j] - single.cost) <= 1e-12 * abs(single.cost)
            np.testing.assert_allclose(batched.u0[i, j], single.u0, rtol=1e-12, atol=0)
    # a horizon per candidate (no sharing) gives the same numbers
    unshared = solve_dare(B, np.broadcast_to(r_tilde, (trials, N, H + 1, 6)), e0, weights, c_H)
    np.testing.assert_array_equal(unshared.cost, batched.cost)


def test_control_is_independent_of_sigma(problem: tuple[np.ndarray, ...]) -> None:
    """Zero-mean uncertainty changes the expected cost, not the control (paper, eq. 9)."""
    B, r_tilde, e0 = problem
    aware = solve_dare(B, r_tilde, e0, CostWeights.paper(1000, 0.7))
    blind = solve_dare(B, r_tilde, e0, CostWeights.paper(1000, 0.0))
    np.testing.assert_allclose(aware.u0, blind.u0, rtol=1e-12)
    assert aware.cost > blind.cost


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"Q": -np.eye(6)}, "Q"),
        ({"Q": np.ones((5, 5))}, "Q"),
        ({"R": np.zeros((9, 9))}, "R"),
        ({"R": np.eye(9) * np.nan}, "R"),
        ({"Sigma": -np.eye(3)}, "Sigma"),
        ({"Sigma": np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]])}, "Sigma"),
        ({"kappa": -1.0}, "kappa"),
        ({"kappa": float("inf")}, "kappa"),
    ],
)
def test_bad_weights_are_named(kwargs: dict[str, object], name: str) -> None:
    base: dict[str, object] = {"Q": np.eye(6), "R": np.eye(9), "Sigma": np.eye(3), "kappa": 1.0}
    base.update(kwargs)
    with pytest.raises(ParameterError) as info:
        CostWeights(**base)  # type: ignore[arg-type]
    assert info.value.name == name


def test_bad_arrays_are_named(problem: tuple[np.ndarray, ...]) -> None:
    B, r_tilde, e0 = problem
    w = CostWeights.paper(1000, 0.4)
    cases = [
        (B[:5], r_tilde, e0, "B"),
        (B, r_tilde[:1], e0, "r_tilde"),  # H = 0
        (B, r_tilde, np.full(6, np.nan), "e0"),
        (B, r_tilde, e0[:3], "e0"),
        (np.where(np.eye(6, 9) > 0, np.inf, B), r_tilde, e0, "B"),
        (np.empty((0, 6, 9)), r_tilde, e0, "B"),
        (np.stack([B, B]), r_tilde, np.stack([e0, e0, e0]), "B, r_tilde, e0, terminal_cost"),
    ]
    for b, r, e, name in cases:
        with pytest.raises(ParameterError) as info:
            solve_dare(b, r, e, w)
        assert info.value.name == name, (name, info.value)
