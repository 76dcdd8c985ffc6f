"""A command is finite and within the limits whatever arrives: ``Limits.clip_command``
against a joint-by-joint reference, on random and hostile inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cotransport.numerics.kinematics import FetchKinematics, Limits

DT = 0.1
HOSTILE = [np.nan, np.inf, -np.inf, 1e308, -1e308, 1e6, -1e6, 0.0, 5e-324]


@pytest.fixture(scope="module")
def limits() -> Limits:
    return FetchKinematics().limits


def reference(limits: Limits, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The rule of the docstring, one number at a time."""

    def within(x: float, bound: float) -> float:
        return 0.0 if math.isnan(x) else min(max(x, -bound), bound)

    out = [within(float(u[0]), float(limits.u_max[0]))]
    for i in range(8):
        bound, x, th = float(limits.u_max[1 + i]), float(u[1 + i]), float(theta[i])
        if not math.isfinite(th):
            out.append(0.0)
            continue
        low = within((float(limits.theta_lower[i]) - th) / DT, bound)
        high = within((float(limits.theta_upper[i]) - th) / DT, bound)
        out.append(min(max(0.0 if math.isnan(x) else x, low), high))
    return np.array(out)


def draws(limits: Limits, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Commands and postures: ordinary, at and far past the limits, and hostile numbers."""
    span = np.where(np.isfinite(limits.theta_upper), limits.theta_upper, 4.0)
    base = np.where(np.isfinite(limits.theta_lower), limits.theta_lower, -4.0)
    theta = base + rng.uniform(-0.5, 1.5, (n, 8)) * (span - base)
    u = rng.normal(0.0, 3.0, (n, 9)) * np.concatenate([[1.0], limits.u_max[1:]])
    for array in (theta, u):
        hostile = rng.random(array.shape) < 0.1
        array[hostile] = rng.choice(HOSTILE, hostile.sum())
    at_limit = rng.random(theta.shape) < 0.05
    theta[at_limit] = np.broadcast_to(limits.theta_upper, theta.shape)[at_limit]
    return u, theta


def test_every_command_is_finite_and_within_limits(limits: Limits) -> None:
    rng = np.random.default_rng(7)
    u, theta = draws(limits, rng, 20_000)
    out = limits.clip_command(u, theta, DT)
    assert out.shape == u.shape
    assert np.isfinite(out).all()
    assert (np.abs(out) <= limits.u_max).all()
    finite = np.isfinite(theta)
    inside = finite & (theta >= limits.theta_lower) & (theta <= limits.theta_upper)
    after = theta + DT * out[:, 1:]
    assert (after[inside] <= np.broadcast_to(limits.theta_upper, theta.shape)[inside] + 1e-9).all()
    assert (after[inside] >= np.broadcast_to(limits.theta_lower, theta.shape)[inside] - 1e-9).all()
    above = finite & (theta > limits.theta_upper)  # outside: only back towards the limits
    below = finite & (theta < limits.theta_lower)
    assert (out[:, 1:][above] <= 0).all()
    assert (out[:, 1:][below] >= 0).all()
    assert (out[:, 1:][~finite] == 0).all()
    for row in range(0, len(u), 97):
        np.testing.assert_array_equal(out[row], reference(limits, u[row], theta[row]))


def test_a_command_within_every_limit_is_left_alone(limits: Limits) -> None:
    rng = np.random.default_rng(8)
    theta = np.clip(
        rng.normal(0.0, 0.3, (500, 8)), limits.theta_lower + 1.0, limits.theta_upper - 1.0
    )
    u = rng.uniform(-0.5, 0.5, (500, 9)) * limits.u_max
    np.testing.assert_array_equal(limits.clip_command(u, theta, DT), u)


def test_the_input_is_not_changed(limits: Limits) -> None:
    u, theta = draws(limits, np.random.default_rng(9), 100)
    before = u.copy(), theta.copy()
    limits.clip_command(u, theta, DT)
    np.testing.assert_array_equal(u, before[0])
    np.testing.assert_array_equal(theta, before[1])
