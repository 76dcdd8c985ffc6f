"""Actuator models: a limited command is feasible whatever arrives, the base keeps its arc,
the latency and lag behave as their definitions say, ideal actuators change nothing."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.numerics.actuators import FETCH, IDEAL, Actuators, Motion
from cotransport.numerics.backends import ActuatedBackend, KinematicBackend, make_backend
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics, Limits
from test_limits import HOSTILE, draws

DT = 0.1
TOL = 1e-9


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics()


def check_feasible(
    actuators: Actuators, out: np.ndarray, previous: np.ndarray, theta: np.ndarray, limits: Limits
) -> None:
    """Every constraint, checked on its own (not through the code under test)."""
    assert np.isfinite(out).all()
    caps = np.minimum(np.asarray(actuators.speed), limits.u_max)
    assert (np.abs(out) <= caps + TOL).all()
    assert actuators.wheel_speed is not None
    rim = np.abs(out[:, 0]) + 0.5 * actuators.track * np.abs(out[:, 1])
    assert (rim <= actuators.wheel_speed + TOL).all()  # the wheel rhombus
    finite = np.isfinite(theta)
    after = np.where(finite, theta + DT * out[:, 1:], 0.0)
    inside = (theta >= limits.theta_lower) & (theta <= limits.theta_upper) & finite
    lower, upper = limits.theta_lower - TOL, limits.theta_upper + TOL
    assert (~inside | ((after >= lower) & (after <= upper))).all()  # stays within
    assert (finite | (out[:, 1:] == 0.0)).all()  # an unknown joint does not move
    # acceleration, wherever the previous command was itself feasible in this state
    step = np.asarray(actuators.acceleration) * DT
    prev_ok = np.all(np.isfinite(previous), axis=1) & np.all(np.abs(previous) <= caps, axis=1)
    prev_ok &= np.abs(previous[:, 0]) + 0.5 * actuators.track * np.abs(previous[:, 1]) <= (
        actuators.wheel_speed
    )
    prev_ok &= np.all(inside | ~np.isfinite(limits.theta_lower), axis=1)
    prev_ok &= np.all(
        np.where(finite, theta + DT * previous[:, 1:], 0.0) <= upper, axis=1
    ) & np.all(np.where(finite, theta + DT * previous[:, 1:], 0.0) >= lower, axis=1)
    prev_ok &= np.all(finite, axis=1)
    assert prev_ok.sum() > len(out) // 4  # the check is not vacuous
    change = np.abs(out - previous)
    assert (change[prev_ok] <= step + TOL).all()


def test_every_limited_command_is_feasible(kin: FetchKinematics) -> None:
    """20,000 states, commands and previous commands: ordinary, past every limit, hostile."""
    rng = np.random.default_rng(3)
    u, theta = draws(kin.limits, rng, 20_000)
    previous, _ = draws(kin.limits, rng, 20_000)
    ordinary = slice(0, 10_000)  # half of them in an ordinary state, moving slowly
    theta[ordinary] = np.array(CARRY_POSTURE) + rng.normal(0.0, 0.2, (10_000, 8))
    previous[ordinary] = rng.uniform(-0.3, 0.3, (10_000, 9))
    out = FETCH.limit(u, previous, theta, kin.limits, DT)
    assert out.shape == u.shape
    check_feasible(
        FETCH, out, np.nan_to_num(previous, nan=0.0, posinf=0.0, neginf=0.0), theta, kin.limits
    )
    again = FETCH.limit(out, previous, theta, kin.limits, DT)
    np.testing.assert_allclose(again, out, atol=1e-12)  # a projection: feasible is kept


def test_the_base_keeps_its_arc(kin: FetchKinematics) -> None:
    """v = 1.0 m/s with η = 4.5 rad/s needs 1.84 m/s at the outer rim: both are scaled, the
    curvature η/v is kept, and the outer wheel turns at exactly its limit."""
    u = np.zeros((1, 9))
    u[0, :2] = 1.0, 4.5
    no_accel = Actuators(name="wheels", wheel_speed=FETCH.wheel_speed, speed=FETCH.speed)
    out = no_accel.limit(u, np.zeros((1, 9)), np.array([CARRY_POSTURE]), kin.limits, DT)
    v, eta = out[0, :2]
    assert eta / v == pytest.approx(4.5)
    assert v + 0.5 * FETCH.track * eta == pytest.approx(FETCH.wheel_speed)
    assert 1.0 + 0.5 * FETCH.track * 4.5 == pytest.approx(1.843, abs=1e-3)  # the figure


def test_acceleration_moves_along_the_line_from_the_previous_command(kin: FetchKinematics) -> None:
    previous = np.zeros((1, 9))
    previous[0, :2] = 0.2, 0.0
    u = np.zeros((1, 9))
    u[0, :2] = -0.2, 0.6  # reverse and turn: 0.4 m/s and 0.6 rad/s of change
    out = FETCH.limit(u, previous, np.array([CARRY_POSTURE]), kin.limits, DT)
    change = out[0, :2] - previous[0, :2]
    assert change[0] == pytest.approx(-0.075)  # 0.75 m/s² for 0.1 s: the binding one
    assert change[1] / change[0] == pytest.approx(0.6 / -0.4)  # the direction of change


@pytest.mark.parametrize("value", HOSTILE)
def test_hostile_previous_commands_are_harmless(kin: FetchKinematics, value: float) -> None:
    previous = np.full((3, 9), value)
    out = FETCH.limit(
        np.full((3, 9), 0.3), previous, np.tile(np.array(CARRY_POSTURE), (3, 1)), kin.limits, DT
    )
    assert np.isfinite(out).all()
    assert (np.abs(out) <= np.asarray(FETCH.speed) + TOL).all()


def test_latency_and_lag_follow_their_definitions() -> None:
    """Latency 2: a step command acts two periods later; then the velocity closes 1 − e^(−τ/T)
    of its gap each period."""
    actuators = Actuators(name="slow", latency_steps=2, lag_s=0.05)
    motion = Motion(actuators, 1, DT)
    step = np.ones((1, 9))
    velocities = [motion.advance(step)[0, 0] for _ in range(5)]
    alpha = 1.0 - np.exp(-DT / 0.05)
    expected = [0.0, 0.0, alpha, alpha + (1 - alpha) * alpha, 1 - (1 - alpha) ** 3]
    np.testing.assert_allclose(velocities, expected, atol=1e-15)
    ahead = Motion(actuators, 1, DT)
    ahead.advance(step)
    predicted = [v[0, 0] for v in ahead.ahead()]  # what the next two periods will get
    truth = [ahead.advance(np.zeros((1, 9)))[0, 0] for _ in range(2)]
    np.testing.assert_allclose(predicted, truth, atol=1e-15)


def test_ideal_actuators_change_nothing(kin: FetchKinematics) -> None:
    assert IDEAL.ideal
    assert not FETCH.ideal
    assert isinstance(make_backend("kinematic", kin, DT, IDEAL), KinematicBackend)
    assert isinstance(make_backend("kinematic", kin, DT, FETCH), ActuatedBackend)


def test_the_actuated_backend_reports_what_it_took(kin: FetchKinematics) -> None:
    """A sudden 1 m/s command: the robot took 0.075 m/s (the acceleration limit), and moved
    only a period later (the latency)."""
    backend = make_backend("kinematic", kin, DT, FETCH)
    backend.reset(np.zeros((1, 2)), np.array([CARRY_POSTURE]))
    u = np.zeros((1, 9))
    u[0, 0] = 1.0
    base, _, taken = backend.step(u)
    assert taken[0, 0] == pytest.approx(0.075)
    assert base[0, 0] == 0.0  # the latency: nothing moved yet
    base, _, taken = backend.step(u)
    assert taken[0, 0] == pytest.approx(0.15)
    alpha = FETCH.lag_gain(DT)
    assert base[0, 0] == pytest.approx(DT * alpha * 0.075)  # the first command, lagged
