"""Human uncertainty: r(k) = r̃(k) + D Σ_{τ≤k} ϖ(τ), ϖ ~ N(0, Σ) (paper, eq. 1)."""

from __future__ import annotations

import numpy as np

from cotransport.checks import FloatArray, positive_int, symmetric_matrix


def covariance_root(Sigma: FloatArray) -> FloatArray:
    """L with L Lᵀ = Σ for a PSD Σ (3, 3), singular allowed (eigen-decomposition)."""
    Sigma = symmetric_matrix(Sigma, "Sigma", 3, definite=False)
    values, vectors = np.linalg.eigh(Sigma)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def sample_disturbance(rng: np.random.Generator, Sigma: FloatArray, n_steps: int) -> FloatArray:
    """ϖ(0..n_steps-1), shape (n_steps, 3), drawn from ``rng`` (a seeded generator)."""
    n_steps = positive_int(n_steps, "n_steps")
    return rng.standard_normal((n_steps, 3)) @ covariance_root(Sigma).T


def realized_reference(r_tilde: FloatArray, disturbance: FloatArray) -> FloatArray:
    """r = r̃ + D·cumsum(ϖ): the accumulated positional disturbance persists.

    Args:
        r_tilde: (T, 6) predicted or nominal poses.
        disturbance: (..., T, 3) the draws ϖ(0..T-1).

    Returns:
        (..., T, 6) the reference the human actually leads along.
    """
    offsets = np.cumsum(disturbance, axis=-2)
    r = np.broadcast_to(r_tilde, (*offsets.shape[:-1], 6)).copy()
    r[..., :3] += offsets
    return r
