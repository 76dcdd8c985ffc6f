"""The rate-aware command: the paper's u*(0) when the rate is free, and the minimizer of its
objective otherwise (checked against the stacked least-squares problem, not the recursion)."""

from __future__ import annotations

import numpy as np

from cotransport.numerics.dare import CostWeights, reference_steps, solve_dare
from cotransport.numerics.rate_control import rate_aware_input, rate_weight

RNG = np.random.default_rng(5)


def problem(lanes: int, H: int) -> tuple[np.ndarray, ...]:
    B = RNG.normal(0.0, 0.1, (lanes, 6, 9))
    r = np.cumsum(RNG.normal(0.0, 0.02, (lanes, H + 1, 6)), axis=1)
    e0 = RNG.normal(0.0, 0.03, (lanes, 6))
    u_before = RNG.normal(0.0, 0.2, (lanes, 9))
    return B, r, e0, u_before


def test_a_free_rate_gives_the_papers_input() -> None:
    weights = CostWeights.paper(1000, 0.4)
    B, r, e0, u_before = problem(20, 8)
    ours = rate_aware_input(
        B, e0, reference_steps(r), u_before, weights.Q, weights.R, np.zeros((9, 9))
    )
    paper = solve_dare(B, r, e0, weights).u0
    np.testing.assert_allclose(ours, paper, rtol=1e-9, atol=1e-12)


def test_the_input_minimizes_its_objective() -> None:
    """The objective written out over the stacked inputs u(0..H−1), minimized by least
    squares: its first input is the recursion's."""
    weights = CostWeights.paper(500, 0.7)
    H, lanes = 4, 6
    B, r, e0, u_before = problem(lanes, H)
    W = rate_weight(np.full(9, 1.5), 0.1, weight=0.3)
    d = reference_steps(r)
    ours = rate_aware_input(B, e0, d, u_before, weights.Q, weights.R, W)
    q, rr, w = (np.linalg.cholesky(m).T for m in (weights.Q, weights.R, W))
    for lane in range(lanes):
        rows, rhs = [], []
        for k in range(1, H + 1):  # e(k) = e0 + Σ_{j<k} (B u(j) + d(j))
            block = np.zeros((6, 9 * H))
            for j in range(k):
                block[:, 9 * j : 9 * j + 9] = B[lane]
            rows.append(q @ block)
            rhs.append(-q @ (e0[lane] + d[lane, :k].sum(axis=0)))
        for k in range(H):
            block = np.zeros((9, 9 * H))
            block[:, 9 * k : 9 * k + 9] = np.eye(9)
            rows.append(rr @ block)
            rhs.append(np.zeros(9))
            change = block.copy()
            if k:
                change[:, 9 * (k - 1) : 9 * k] = -np.eye(9)
            rows.append(w @ change)
            rhs.append(w @ u_before[lane] if k == 0 else np.zeros(9))
        stacked, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        np.testing.assert_allclose(ours[lane], stacked[:9], rtol=1e-7, atol=1e-10)
