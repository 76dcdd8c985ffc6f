"""The built-in trajectories, and the human disturbance model."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.disturbance import realized_reference, sample_disturbance
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import trajectory

START = FetchKinematics().ee_pose(np.zeros(2), np.array(CARRY_POSTURE))


@pytest.mark.parametrize(
    ("name", "pace"), [("A", 0.6), ("B", 0.25), ("slalom", 0.18), ("meander", 0.18)]
)
def test_trajectory_shape_and_pace(name: str, pace: float) -> None:
    traj = trajectory(name, START)
    assert traj.name == name
    assert traj.poses.shape == (500, 6)
    assert traj.dt_s == 0.1
    np.testing.assert_array_equal(traj.poses[0], START)
    speed = np.linalg.norm(np.diff(traj.poses[:, :3], axis=0), axis=1) / traj.dt_s
    # the pace after the ramp from rest (the height changes add a little), below 1 m/s
    assert pace <= np.median(speed[50:]) < 1.01 * pace
    assert speed.max() < 1.05 * pace + 0.1
    np.testing.assert_array_equal(traj.poses[:, 3:5], np.tile(START[3:5], (500, 1)))


def test_the_paper_paths_are_the_first_ones_at_another_pace() -> None:
    """A is the slalom walked faster: the same curve, further along it in the same time."""
    a, slalom = trajectory("A", START).poses, trajectory("slalom", START).poses
    on_a = [np.min(np.linalg.norm(a[:, :2] - p, axis=1)) for p in slalom[::10, :2]]
    assert max(on_a) < 0.06  # every slalom point lies on A (A's points are 6 cm apart)


@pytest.mark.parametrize(("smooth", "sharp"), [("A", "B"), ("slalom", "meander")])
def test_b_turns_sharply_and_a_does_not(smooth: str, sharp: str) -> None:
    yaw_rate = {n: np.abs(np.diff(trajectory(n, START).poses[:, 5])) / 0.1 for n in (smooth, sharp)}
    assert yaw_rate[smooth].max() < 0.6
    assert yaw_rate[sharp].max() > 1.0
    assert yaw_rate[sharp].max() < 4.5  # the base's yaw-rate limit


def test_unknown_trajectory() -> None:
    with pytest.raises(UnknownNameError, match="'A', 'B', 'meander', 'slalom'"):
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
