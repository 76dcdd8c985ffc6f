"""Closed-loop trials on the kinematic backend, and the true cost C_total of the paper.

The robot tracks the realized reference r = r̃ + D·cumsum(ϖ) (the human's handle). At step
t it observes r(t); the planner gets the horizon expected from what has been observed (in
nominal mode r̃(t..t+H) shifted by the observed offset r(t) − r̃(t): the accumulated
disturbance persists and future increments have zero mean). The command is integrated
by a backend (backends.py): exactly by default, or under MuJoCo physics; the EE pose comes from
the full forward kinematics, not the linearization.

C_total = Σ_{t=1}^{T−1} ‖e(t)‖²_Q + Σ_{t=0}^{T−2} (‖u(t)‖²_R + κ‖θ̄(t) − θ(t)‖²), the paper's
true cost over the T − 1 transitions of a T-point trajectory, where u(t) is the command the
robot executed (pose change included) and θ̄(t) the pose selected at step t.
"""

from __future__ import annotations

import time
from typing import NamedTuple, Protocol

import numpy as np

from cotransport.checks import FloatArray, positive_int
from cotransport.numerics.backends import Backend, KinematicBackend
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.disturbance import realized_reference
from cotransport.numerics.human import TrialRandomness
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Planner, PlannerConfig
from cotransport.numerics.pose import pose_error


class HorizonSource(Protocol):
    """Where the planner's horizon reference comes from (nominal, or a predictor)."""

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        """r(step..step+H) expected given ``observed`` = r(0..step), (trials, step+1, 6);
        returns (trials, H+1, 6) with r(step) first."""
        ...


class NominalHorizon:
    """The nominal r̃ is known: shift it by the observed offset (the conditional mean)."""

    def __init__(self, r_tilde: FloatArray, horizon: int) -> None:
        self.horizon_steps = positive_int(horizon, "horizon")
        # pad so that a horizon running past the end holds the last pose
        self._padded = np.concatenate([r_tilde, np.repeat(r_tilde[-1:], horizon, axis=0)])
        self._r_tilde = r_tilde

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        window = self._padded[step : step + self.horizon_steps + 1]  # (H+1, 6)
        offset = observed[:, -1, :3] - self._r_tilde[step, :3]  # (trials, 3)
        out = np.broadcast_to(window, (observed.shape[0], *window.shape)).copy()
        out[..., :3] += offset[:, None, :]
        return out


class ClosedLoopResult(NamedTuple):
    """Outcome of a batch of trials."""

    cost_total: FloatArray  # (trials,) C_total
    tracking_cost: FloatArray  # (trials,) Σ ‖e‖²_Q
    input_cost: FloatArray  # (trials,) Σ ‖u‖²_R
    pose_cost: FloatArray  # (trials,) Σ κ‖θ̄ − θ‖²
    step_cost: FloatArray  # (trials, T−1) cost of each transition t → t+1
    ee_poses: FloatArray  # (trials, T, 6) the tracked path s(t)
    thetas: FloatArray  # (trials, T, 8) the poses θ(t)
    references: FloatArray  # (trials, T, 6) the realized reference r(t)
    plan_seconds: FloatArray  # (T−1,) wall time of each batched planning call


def transition_costs(
    weights: CostWeights,
    ee_next: FloatArray,
    r_next: FloatArray,
    u: FloatArray,
    theta_bar: FloatArray,
    theta: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The terms of C_total for one transition t -> t+1, per trial (arrays (trials,)):
    ‖e(t+1)‖²_Q, ‖u(t)‖²_R and κ‖θ̄(t) − θ(t)‖²."""
    e = pose_error(ee_next, r_next)
    delta = theta_bar - theta
    return (
        np.einsum("ti,ij,tj->t", e, weights.Q, e),
        np.einsum("ti,ij,tj->t", u, weights.R, u),
        weights.kappa * np.einsum("ti,ti->t", delta, delta),
    )


def run_closed_loop(
    kinematics: FetchKinematics,
    config: PlannerConfig,
    r_tilde: FloatArray,
    theta_start: FloatArray,
    randomness: TrialRandomness,
    horizon_source: HorizonSource | None = None,
    backend: Backend | None = None,
) -> ClosedLoopResult:
    """Run a batch of trials of one algorithm along the nominal trajectory ``r_tilde``.

    Args:
        kinematics: The robot model.
        config: Algorithm 1's configuration (variant, weights, horizon...).
        r_tilde: (T, 6) nominal trajectory; r_tilde[0] should be the EE pose at
            ``theta_start`` with the base at the origin.
        theta_start: (8,) initial θ; the base starts at (0, 0).
        randomness: Per-trial draws (:func:`trial_randomness`).
        horizon_source: Horizon provider; nominal (:class:`NominalHorizon`) by default.
        backend: What executes the commands; the exact kinematics by default.
    """
    planner = Planner(kinematics, config)
    source = horizon_source or NominalHorizon(r_tilde, config.horizon)
    robot = backend or KinematicBackend(kinematics, config.dt_s)
    trials, n_points = randomness.disturbance.shape[:2]
    W = config.weights  # the true cost uses Σ-independent terms only
    r = realized_reference(r_tilde, randomness.disturbance)  # (trials, T, 6)
    base: FloatArray = np.zeros((trials, 2))
    theta: FloatArray = np.tile(theta_start, (trials, 1))
    ee = np.empty((trials, n_points, 6))
    ee[:, 0] = kinematics.ee_pose(base, theta)
    thetas = np.empty((trials, n_points, theta.shape[1]))
    thetas[:, 0] = theta
    robot.reset(base, theta)
    tracking = np.zeros((trials, n_points - 1))
    inputs = np.zeros_like(tracking)
    pose = np.zeros_like(tracking)
    plan_seconds = np.empty(n_points - 1)
    for t in range(n_points - 1):
        started = time.perf_counter()
        horizon = source.horizon(t, r[:, : t + 1])
        plan = planner.plan(base, theta, horizon, randomness.candidate_noise[:, t], t)
        plan_seconds[t] = time.perf_counter() - started
        theta_before = theta
        base, theta, u = robot.step(plan.u)
        ee[:, t + 1] = kinematics.ee_pose(base, theta)
        thetas[:, t + 1] = theta
        tracking[:, t], inputs[:, t], pose[:, t] = transition_costs(
            W, ee[:, t + 1], r[:, t + 1], u, plan.theta_bar, theta_before
        )
    step_cost = tracking + inputs + pose
    return ClosedLoopResult(
        cost_total=step_cost.sum(axis=1),
        tracking_cost=tracking.sum(axis=1),
        input_cost=inputs.sum(axis=1),
        pose_cost=pose.sum(axis=1),
        step_cost=step_cost,
        ee_poses=ee,
        thetas=thetas,
        references=r,
        plan_seconds=plan_seconds,
    )
