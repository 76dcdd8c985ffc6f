"""The disturbance-aware DARE of Theorem 1: expected horizon cost J* and the control u*(0).

Problem (paper eq. 5), for one candidate pose θ̄ with B̄ = B(θ̄) held over the horizon:

    min_u E[ Σ_{k=0..H} ‖e(k)‖²_Q ] + Σ_{k=0..H-1} ‖u(k)‖²_R + κ‖θ̄ − θ₀‖²
    e(k+1) = e(k) + B̄ u(k) + r̃(k) − r̃(k+1) − D ϖ(k+1),   ϖ ~ N(0, Σ),  D = [I₃ 0]ᵀ

Its optimal cost-to-go is ‖e‖²_P(k) + 2eᵀp(k) + c(k), with the backward recursion of
Theorem 1 from P(H) = Q, p(H) = 0, c(H) = κ‖θ̄ − θ₀‖².

:func:`solve_dare` evaluates any batch of candidates (and trials) in one compiled call;
:func:`dare_reference` is the same recursion written as in the paper, one candidate at a
time in numpy, kept for verification and as the benchmark's per-candidate loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from cotransport.checks import (
    FloatArray,
    as_float_array,
    finite_float,
    positive_int,
    symmetric_matrix,
)
from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics import _kernels
from cotransport.numerics.pose import ANGLES, wrap_angle
from cotransport.numerics.robots import FETCH_ROBOT

NX = 6
#: m, the inputs of the Fetch's u (its description's): what the wire's shapes follow.
NU = FETCH_ROBOT.n_input
#: D maps the positional disturbance ϖ ∈ R³ into the pose: orientation is not disturbed.
D = np.vstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class CostWeights:
    """Weights of the horizon cost and the disturbance covariance.

    Attributes:
        Q: (6, 6) tracking weight, positive semi-definite.
        R: (9, 9) input weight, positive definite.
        Sigma: (3, 3) covariance of ϖ (m² per step), positive semi-definite.
        kappa: Weight of the pose change ‖θ̄ − θ₀‖² (per rad²), >= 0.
        n_input: m, the size of u and of R (the Fetch's 9 unless the robot's differs).
    """

    Q: FloatArray
    R: FloatArray
    Sigma: FloatArray
    kappa: float = 1.0
    n_input: int = NU
    R_inv: FloatArray = field(init=False, repr=False, compare=False)
    S: FloatArray = field(init=False, repr=False, compare=False)  # D Σ Dᵀ, (6, 6)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "Q", symmetric_matrix(self.Q, "Q", NX, definite=False))
        set_(self, "R", symmetric_matrix(self.R, "R", self.n_input, definite=True))
        set_(self, "Sigma", symmetric_matrix(self.Sigma, "Sigma", 3, definite=False))
        set_(self, "kappa", finite_float(self.kappa, "kappa", minimum=0.0))
        set_(self, "R_inv", np.ascontiguousarray(np.linalg.inv(self.R)))
        set_(self, "S", np.ascontiguousarray(D @ self.Sigma @ D.T))

    @classmethod
    def paper(
        cls, Q_scale: float, q: float, kappa: float = 1.0, sigma: str = "std", n_input: int = NU
    ) -> CostWeights:
        """Q = Q_scale·I₆, R = I_m and Σ from :func:`sigma_from_q`: the paper's settings."""
        return cls(
            Q=Q_scale * np.eye(NX), R=np.eye(n_input), Sigma=sigma_from_q(q, sigma), kappa=kappa,
            n_input=n_input,
        )  # fmt: skip

    def without_uncertainty(self) -> CostWeights:
        """The same weights with Σ = 0 (the PO-NHU baseline scores candidates this way)."""
        return CostWeights(
            Q=self.Q, R=self.R, Sigma=np.zeros((3, 3)), kappa=self.kappa, n_input=self.n_input
        )


#: The paper's per-axis magnitudes of the human disturbance (x, y, z), "meters".
PAPER_SIGMA_DIAG = (0.015, 0.025, 0.015)


class SigmaConvention(StrEnum):
    """How the paper's Σ = q·diag(0.015, 0.025, 0.015) "(meters)" is read (:func:`sigma_from_q`)."""

    STD = "std"  # ours: the entries are standard deviations in m
    LITERAL = "literal"  # as printed: the entries are the covariance in m²


SIGMA_CONVENTIONS = tuple(c.value for c in SigmaConvention)


def sigma_from_q(q: float, convention: str = "std") -> FloatArray:
    """Σ = q·diag(σ²) with σ = (0.015, 0.025, 0.015) m, or literally q·diag(0.015, ...).

    The paper writes Σ = q·diag(0.015, 0.025, 0.015) "(meters)". Read literally as a
    covariance in m², a step's disturbance has a standard deviation of 8-10 cm, the
    accumulated walk leaves the arm's reach within seconds (about ±1.7 m in height over 500
    steps) and no controller can get below E[C_total] >= (T−1)·tr(Q_pos Σ) = 11,000 for
    Q = 1000·I, q = 0.4, sixteen times the paper's 687. Read as standard deviations in
    metres (``"std"``, the default), the same bound is 215 and the paper's figures are in
    range. ``"literal"`` keeps the other reading available.

    Raises:
        ParameterError: q < 0 or not finite; an unknown convention.
    """
    q = finite_float(q, "q", minimum=0.0)
    if convention not in SIGMA_CONVENTIONS:
        raise UnknownNameError("sigma convention", convention, list(SIGMA_CONVENTIONS))
    entries = np.asarray(PAPER_SIGMA_DIAG)
    return q * np.diag(entries**2 if convention == "std" else entries)


class DareSolution(NamedTuple):
    """Result of :func:`solve_dare`; leading axes are the broadcast batch shape."""

    cost: FloatArray  # (...,): J* = ‖e₀‖²_P(0) + 2e₀ᵀp(0) + c(0)
    u0: FloatArray  # (..., 9): u*(0), the first input of the optimal policy
    P0: FloatArray  # (..., 6, 6)
    p0: FloatArray  # (..., 6)
    c0: FloatArray  # (...,)


def reference_steps(r_tilde: FloatArray) -> FloatArray:
    """d(k) = r̃(k) − r̃(k+1) for a horizon r̃ (..., H+1, 6), angle parts wrapped."""
    d = r_tilde[..., :-1, :] - r_tilde[..., 1:, :]
    d[..., ANGLES] = wrap_angle(d[..., ANGLES])
    return d


def solve_dare(
    B: FloatArray,
    r_tilde: FloatArray,
    e0: FloatArray,
    weights: CostWeights,
    terminal_cost: FloatArray | float = 0.0,
) -> DareSolution:
    """Solve Theorem 1 for a batch of candidates in one call.

    Batch axes broadcast like numpy: e.g. ``B`` (trials, N, 6, 9) with one horizon per trial
    ``r_tilde`` (trials, 1, H+1, 6) and ``e0`` (trials, N, 6).

    Args:
        B: (..., 6, 9) input matrices B(θ̄).
        r_tilde: (..., H+1, 6) the horizon reference r̃(0..H), H >= 1 (world frame;
            only the steps r̃(k) − r̃(k+1) matter, angles wrapped).
        e0: (..., 6) initial tracking errors s₀ − r(0), angles wrapped.
        weights: Q, R, Σ, κ.
        terminal_cost: (...,) c(H), usually κ‖θ̄ − θ₀‖² (see :func:`pose_change_cost`).

    Returns:
        The expected cost J*, the control u*(0), and P(0), p(0), c(0).

    Raises:
        ParameterError: A wrong shape, a non-finite entry, H < 1, an empty batch, or
            batch shapes that do not broadcast.
    """
    B = as_float_array(B, "B", (*np.shape(B)[:-2], NX, weights.n_input))
    r_tilde = as_float_array(r_tilde, "r_tilde", (*np.shape(r_tilde)[:-2], None, NX))
    if r_tilde.shape[-2] < 2:
        raise ParameterError("r_tilde", "a horizon of H+1 >= 2 poses (H >= 1)", r_tilde.shape)
    e0 = as_float_array(e0, "e0", (*np.shape(e0)[:-1], NX))
    terminal = as_float_array(terminal_cost, "terminal_cost", np.shape(terminal_cost))
    try:
        batch = np.broadcast_shapes(B.shape[:-2], r_tilde.shape[:-2], e0.shape[:-1], terminal.shape)
    except ValueError as exc:
        raise ParameterError(
            "B, r_tilde, e0, terminal_cost",
            "batch shapes that broadcast",
            (B.shape, r_tilde.shape, e0.shape, terminal.shape),
        ) from exc
    if math.prod(batch) == 0:
        raise ParameterError("B", "a non-empty candidate batch", B.shape)
    return _solve(B, reference_steps(r_tilde), e0, weights, terminal, batch)


def _solve(
    B: FloatArray,
    d: FloatArray,
    e0: FloatArray,
    weights: CostWeights,
    terminal: FloatArray,
    batch: tuple[int, ...],
) -> DareSolution:
    """Kernel call on validated inputs. ``d`` (..., H, 6) are the reference steps.

    When ``d``'s batch is ``batch[:-1] + (1,)`` (one horizon shared by the candidates of a
    trial) it is passed once per trial rather than copied per candidate.
    """
    H = d.shape[-2]
    m = math.prod(batch)
    if len(batch) >= 1 and d.shape[:-2] == (*batch[:-1], 1):
        group = batch[-1]
        d_flat = np.ascontiguousarray(d)
    else:
        group = 1
        d_flat = np.ascontiguousarray(np.broadcast_to(d, (*batch, H, NX)))
    nu = weights.n_input
    B_flat = np.ascontiguousarray(np.broadcast_to(B, (*batch, NX, nu)))
    e_flat = np.ascontiguousarray(np.broadcast_to(e0, (*batch, NX)))
    c_flat = np.ascontiguousarray(np.broadcast_to(terminal, batch), dtype=np.float64)
    cost = np.empty(batch)
    u0 = np.empty((*batch, nu))
    P0 = np.empty((*batch, NX, NX))
    p0 = np.empty((*batch, NX))
    c0 = np.empty(batch)
    _kernels.dare(
        m, nu, H, group, B_flat, d_flat, e_flat, c_flat,
        weights.Q, weights.R_inv, weights.S, cost, u0, P0, p0, c0,
    )  # fmt: skip
    return DareSolution(cost, u0, P0, p0, c0)


def pose_change_cost(theta_bar: FloatArray, theta0: FloatArray, kappa: float) -> FloatArray:
    """c(H) = κ‖θ̄ − θ₀‖² for candidates (..., 8) around θ₀ (broadcasting)."""
    delta = np.subtract(theta_bar, theta0)
    return kappa * np.einsum("...i,...i->...", delta, delta)


class DareSequence(NamedTuple):
    """Every quantity of the recursion for one candidate (from :func:`dare_reference`)."""

    P: FloatArray  # (H+1, 6, 6)
    p: FloatArray  # (H+1, 6)
    c: FloatArray  # (H+1,)
    K: FloatArray  # (H, 9, 6): u*(k) = −K(k) e(k) − k(k)
    k: FloatArray  # (H, 9)
    cost: float
    u0: FloatArray  # (9,)


def dare_reference(
    B: FloatArray,
    r_tilde: FloatArray,
    e0: FloatArray,
    weights: CostWeights,
    terminal_cost: float = 0.0,
) -> DareSequence:
    """Theorem 1 for one candidate, transcribed from the paper with M = (R + BᵀP'B)⁻¹Bᵀ.

    Args:
        B: (6, 9). r_tilde: (H+1, 6). e0: (6,). See :func:`solve_dare`.
    """
    B = as_float_array(B, "B", (NX, weights.n_input))
    r_tilde = as_float_array(r_tilde, "r_tilde", (None, NX))
    e0 = as_float_array(e0, "e0", (NX,))
    H = positive_int(r_tilde.shape[0] - 1, "horizon H")
    Q, R, S = weights.Q, weights.R, weights.S
    d = reference_steps(r_tilde)
    P = np.empty((H + 1, NX, NX))
    p = np.empty((H + 1, NX))
    c = np.empty(H + 1)
    K = np.empty((H, weights.n_input, NX))
    k_ff = np.empty((H, weights.n_input))
    P[H], p[H], c[H] = Q, 0.0, terminal_cost
    for k in range(H - 1, -1, -1):
        Pn, pn, dk = P[k + 1], p[k + 1], d[k]
        M = np.linalg.solve(R + B.T @ Pn @ B, B.T)
        g = Pn @ dk + pn
        P[k] = Q + Pn - Pn @ B @ M @ Pn
        p[k] = pn + Pn @ dk - Pn @ B @ M @ Pn @ dk - Pn @ B @ M @ pn
        c[k] = c[k + 1] + dk @ Pn @ dk + np.trace(S @ Pn) - g @ B @ M @ g + 2.0 * dk @ pn
        K[k] = M @ Pn
        k_ff[k] = M @ g
    cost = float(e0 @ P[0] @ e0 + 2.0 * e0 @ p[0] + c[0])
    u0 = -K[0] @ e0 - k_ff[0]
    return DareSequence(P, p, c, K, k_ff, cost, u0)
