"""Trajectories A and B, and the human disturbance model."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.disturbance import realized_reference, sample_disturbance
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import trajectory

START = FetchKinematics().ee_pose(np.zeros(2), np.array(CARRY_POSTURE))


@pytest.mark.parametrize("name", ["A", "B"])
def test_trajectory_shape_and_pace(name: str) -> None:
    traj = trajectory(name, START)
    assert traj.poses.shape == (500, 6)
    assert traj.dt_s == 0.1
    np.testing.assert_array_equal(traj.poses[0], START)
    speed = np.linalg.norm(np.diff(traj.poses[:, :3], axis=0), axis=1) / traj.dt_s
    assert speed.max() < 0.25  # a walking carry, far below the base's 1 m/s
    np.testing.assert_array_equal(traj.poses[:, 3:5], np.tile(START[3:5], (500, 1)))


def test_b_turns_sharply_and_a_does_not() -> None:
    yaw_rate = {n: np.abs(np.diff(trajectory(n, START).poses[:, 5])) / 0.1 for n in "AB"}
    assert yaw_rate["A"].max() < 0.3
    assert yaw_rate["B"].max() > 1.0
    assert yaw_rate["B"].max() < 4.5  # the base's yaw-rate limit


def test_unknown_trajectory() -> None:
    with pytest.raises(UnknownNameError, match="'A', 'B'"):
        trajectory("C", START)


def test_disturbance_statistics_and_persistence() -> None:
    Sigma = sigma_from_q(0.7)
    draws = sample_disturbance(np.random.default_rng(1), Sigma, 200_000)
    # diagonal within 2 %, off-diagonal within about 6 standard errors (6e-7 each)
    np.testing.assert_allclose(np.cov(draws.T), Sigma, rtol=0.02, atol=4e-6)
    again = sample_disturbance(np.random.default_rng(1), Sigma, 200_000)
    np.testing.assert_array_equal(draws, again)
    r_tilde = trajectory("A", START).poses
    w = sample_disturbance(np.random.default_rng(2), Sigma, 500)
    r = realized_reference(r_tilde, w)
    np.testing.assert_allclose(r[:, :3] - r_tilde[:, :3], np.cumsum(w, axis=0))
    np.testing.assert_array_equal(r[:, 3:], r_tilde[:, 3:])  # D leaves orientation alone


def test_sigma_conventions() -> None:
    np.testing.assert_allclose(
        np.diag(sigma_from_q(0.4)), 0.4 * np.array([0.015, 0.025, 0.015]) ** 2
    )
    np.testing.assert_allclose(np.diag(sigma_from_q(0.4, "literal")), [0.006, 0.01, 0.006])
    with pytest.raises(ParameterError, match="q"):
        sigma_from_q(-0.1)
    with pytest.raises(UnknownNameError):
        sigma_from_q(0.4, "variance")
