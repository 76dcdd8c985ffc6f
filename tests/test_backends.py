"""Backends: MuJoCo physics against the exact kinematics, and the robot-side limits."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics.backends import KinematicBackend, make_backend
from cotransport.numerics.closed_loop import run_closed_loop
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.mujoco_backend import MujocoBackend
from cotransport.numerics.planning import PlannerConfig
from cotransport.numerics.trajectories import trajectory

DT = 0.1


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


def test_mujoco_agrees_with_kinematics_on_a_smooth_trajectory(kin: FetchKinematics) -> None:
    start = np.array(CARRY_POSTURE)
    r_tilde = trajectory("slalom", kin.ee_pose(np.zeros(2), start)).poses
    weights = CostWeights.paper(1000, 0.0)
    config = PlannerConfig(weights=weights)
    rnd = trial_randomness(0, range(2), weights.Sigma, len(r_tilde), 12)
    exact = run_closed_loop(kin, config, r_tilde, start, rnd)
    physics = run_closed_loop(kin, config, r_tilde, start, rnd, backend=MujocoBackend(kin, DT))
    np.testing.assert_allclose(physics.cost_total, exact.cost_total, rtol=0.08)
    err = np.linalg.norm(physics.ee_poses[..., :3] - r_tilde[:, :3], axis=-1)
    assert err.max() < 0.03


def test_mujoco_holds_still_and_moves_like_the_command(kin: FetchKinematics) -> None:
    theta = np.array([CARRY_POSTURE])
    sim = MujocoBackend(kin, DT)
    sim.reset(np.zeros((1, 2)), theta)
    for _ in range(10):
        _, th, _ = sim.step(np.zeros((1, 9)))
    np.testing.assert_allclose(th, theta, atol=1e-3)  # gravity compensated, torso held
    u = np.array([[0.2, 0.3, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]])
    exact = KinematicBackend(kin, DT)
    exact.reset(np.zeros((1, 2)), theta)
    sim.reset(np.zeros((1, 2)), theta)
    for _ in range(10):
        b_sim, th_sim, _ = sim.step(u)
        b_ex, th_ex, _ = exact.step(u)
    np.testing.assert_allclose(th_sim, th_ex, atol=0.02)
    np.testing.assert_allclose(b_sim, b_ex, atol=0.01)


@pytest.mark.parametrize("name", ["kinematic", "mujoco"])
def test_backends_enforce_the_limits(kin: FetchKinematics, name: str) -> None:
    robot = make_backend(name, kin, DT)
    theta = np.array([CARRY_POSTURE])
    theta[0, 2] = kin.limits.theta_upper[2] - 0.05
    robot.reset(np.zeros((1, 2)), theta)
    for _ in range(5):
        _, th, executed = robot.step(np.full((1, 9), 50.0))
        assert np.all(np.abs(executed) <= kin.limits.u_max)
    assert th[0, 2] <= kin.limits.theta_upper[2] + 0.01


def test_bad_backend_settings(kin: FetchKinematics) -> None:
    with pytest.raises(UnknownNameError, match="kinematic"):
        make_backend("gazebo", kin, DT)
    with pytest.raises(ParameterError, match="timestep_s"):
        MujocoBackend(kin, DT, timestep_s=0.003)
