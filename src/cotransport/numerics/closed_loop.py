"""Closed-loop trials on the kinematic backend, and the true cost C_total of the paper.

The robot tracks the realized reference r = r̃ + D·cumsum(ϖ) (the human's handle). At step
t it observes r(t); the planner gets the horizon expected from what has been observed (in
nominal mode r̃(t..t+H) shifted by the observed offset r(t) − r̃(t): the accumulated
disturbance persists and future increments have zero mean). The command is integrated
by a backend (backends.py): exactly by default, or under MuJoCo physics; the EE pose comes from
the full forward kinematics, not the linearization.

Two accountings of the true cost over the T − 1 transitions of a T-point trajectory:

* the paper's (the default): C_total = Σ_{t=1}^{T−1} ‖e(t)‖²_Q + Σ_{t=0}^{T−2} (‖u(t)‖²_R +
  κ‖θ̄(t) − θ(t)‖²), u(t) the MPC's input u*(0) and the pose change paid through κ alone;
* ``executed``: the same with u(t) the command the robot executed, which holds the pose
  change (θ̄ − θ)/τ as well, so a pose change is paid through R too (about 1/τ² = 100
  times κ's charge with R = I): what the robot's actuators did.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from cotransport.checks import FloatArray, positive_int
from cotransport.numerics.actuators import IDEAL, Actuators, Motion
from cotransport.numerics.backends import Backend, integrate, make_backend
from cotransport.numerics.dare import CostWeights, reference_steps
from cotransport.numerics.disturbance import realized_reference
from cotransport.numerics.human import TrialRandomness
from cotransport.numerics.kinematics import RobotKinematics
from cotransport.numerics.planning import (
    Plan,
    Planner,
    PlannerConfig,
    ScoreError,
    Scorer,
    plan_lanes,
)
from cotransport.numerics.pose import pose_error
from cotransport.numerics.rate_control import rate_aware_input, rate_weight

#: An executed rate at least this fraction of its speed cap is at the cap (the clip's
#: rounding).
CAP_FRACTION = 1.0 - 1e-9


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

    cost_total: FloatArray  # (trials,) C_total, the paper's accounting
    cost_total_executed: FloatArray  # (trials,) C_total charging the executed commands
    tracking_cost: FloatArray  # (trials,) Σ ‖e‖²_Q
    input_cost: FloatArray  # (trials,) Σ ‖u*(0)‖²_R, the MPC's inputs (the paper's)
    executed_input_cost: FloatArray  # (trials,) Σ ‖u‖²_R of the executed commands
    pose_cost: FloatArray  # (trials,) Σ κ‖θ̄ − θ‖²
    step_cost: FloatArray  # (trials, T−1) cost of each transition t → t+1 (the paper's)
    ee_poses: FloatArray  # (trials, T, 6) the tracked path s(t)
    bases: FloatArray  # (trials, T, 2) the base positions (m)
    thetas: FloatArray  # (trials, T, 8) the poses θ(t)
    references: FloatArray  # (trials, T, 6) the realized reference r(t)
    commands: FloatArray  # (trials, T−1, 9) the commands u(t) the planner sent
    plan_seconds: FloatArray  # (T−1,) wall time of each step's planning, scoring included
    sources: list[dict[str, int]]  # (T−1,) who scored how many candidates at each step
    saturated: NDArray[np.bool_]  # (trials, T−1) the step's executed command had an entry
    # at its speed cap, or its θ(t+1) a joint at a position limit
    # (T−1,) realtime, through the services: the periods that ran with u = 0, their
    # command too late for the robot (None: not known, as in process)
    periods_missed: NDArray[np.bool_] | None = None
    rejected: dict[str, dict[str, int]] | None = None  # frames refused, by kind and why

    def late(self, dt_s: float) -> NDArray[np.bool_]:
        """(T−1,) the steps that missed their deadline: planning took longer than ``dt_s``
        (s), or the robot ran the period without a fresh command."""
        late = self.plan_seconds > dt_s
        return late if self.periods_missed is None else late | self.periods_missed

    def deadline_misses(self, dt_s: float) -> int:
        """How many steps missed their deadline (:meth:`late`)."""
        return int(np.sum(self.late(dt_s)))

    @property
    def ee_error_max(self) -> FloatArray:
        """(trials,) the largest EE position error max_t ‖s(t) − r(t)‖ of each trial (m):
        how far the person holding the other end was pulled or pushed at worst."""
        error = self.ee_poses[..., :3] - self.references[..., :3]
        return np.sqrt(np.einsum("tki,tki->tk", error, error)).max(axis=1)

    @property
    def saturated_fraction(self) -> FloatArray:
        """(trials,) the share of each trial's steps with an actuator at its speed cap or a
        joint at a position limit."""
        return (
            self.saturated.mean(axis=1)
            if self.saturated.shape[1]
            else np.zeros(len(self.saturated))
        )

    def totals(self, lane: int) -> dict[str, float]:
        """Lane ``lane``'s C_total in both accountings and its terms, its worst EE error
        and its saturated share, by the names the API's trials and the planner's trial
        lines use."""
        return {
            "cost_total": float(self.cost_total[lane]),
            "cost_total_executed": float(self.cost_total_executed[lane]),
            "tracking": float(self.tracking_cost[lane]),
            "input": float(self.input_cost[lane]),
            "input_executed": float(self.executed_input_cost[lane]),
            "pose": float(self.pose_cost[lane]),
            "ee_error_max": float(self.ee_error_max[lane]),
            "saturated_fraction": float(self.saturated_fraction[lane]),
        }


def transition_costs(
    weights: CostWeights,
    ee_next: FloatArray,
    r_next: FloatArray,
    u_mpc: FloatArray,
    theta_bar: FloatArray,
    theta: FloatArray,
    u_executed: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The terms of C_total for one transition t -> t+1, per trial (arrays (trials,)):
    ‖e(t+1)‖²_Q, ‖u*(0)‖²_R (the paper's input term), κ‖θ̄(t) − θ(t)‖², and ‖u(t)‖²_R of the
    executed command (the ``executed`` accounting's input term)."""
    e = pose_error(ee_next, r_next)
    delta = theta_bar - theta
    return (
        np.einsum("ti,ij,tj->t", e, weights.Q, e),
        np.einsum("ti,ij,tj->t", u_mpc, weights.R, u_mpc),
        weights.kappa * np.einsum("ti,ti->t", delta, delta),
        np.einsum("ti,ij,tj->t", u_executed, weights.R, u_executed),
    )


class Observation(NamedTuple):
    """What the planner knows of every lane (trial) at one step."""

    base_xy: FloatArray  # (lanes, 2) base positions (m, world)
    theta: FloatArray  # (lanes, 8)
    ee_pose: FloatArray  # (lanes, 6) the EE pose s, from the full forward kinematics
    u_executed: FloatArray  # (lanes, 9) the command the robot executed to get here
    human: FloatArray  # (lanes, 6) the observed handle r(t)


class World(Protocol):
    """What the planner acts on: robots that execute commands, and the human it observes.

    In process it is a backend and the simulated human (:class:`SimulatedWorld`); through
    the services it is the sim or the Fetch bridge and the predictor (``runtime.remote``).
    """

    def start(self) -> Observation:
        """The lanes at step 0, at rest."""
        ...

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        """r(step..step+H) (lanes, H+1, 6) given ``observed`` = r(0..step) (lanes, step+1, 6)."""
        ...

    def step(self, step: int, u: FloatArray) -> Observation:
        """Apply the commands u (lanes, 9) of ``step`` for one period; the lanes after it."""
        ...


class SimulatedWorld:
    """A backend's robots at the carry posture and the human of eq. 1, in this process."""

    def __init__(
        self,
        kinematics: RobotKinematics,
        backend: Backend,
        human: FloatArray,
        theta_start: FloatArray,
        horizon_source: HorizonSource,
    ) -> None:
        self.kinematics = kinematics
        self.backend = backend
        self.human = human  # (lanes, T, 6)
        self.theta_start = theta_start
        self.source = horizon_source

    def _observe(
        self, step: int, base: FloatArray, theta: FloatArray, u: FloatArray
    ) -> Observation:
        ee = self.kinematics.ee_pose(base, theta)
        return Observation(base, theta, ee, u, self.human[:, step])

    def start(self) -> Observation:
        lanes = len(self.human)
        base, theta = np.zeros((lanes, 2)), np.tile(self.theta_start, (lanes, 1))
        self.backend.reset(base, theta)
        return self._observe(0, base, theta, np.zeros((lanes, self.kinematics.n_input)))

    def horizon(self, step: int, observed: FloatArray) -> FloatArray:
        return self.source.horizon(step, observed)

    def step(self, step: int, u: FloatArray) -> Observation:
        base, theta, executed = self.backend.step(u)
        return self._observe(step + 1, base, theta, executed)


class ActuatorMirror:
    """The planner's side of non-ideal actuators: every command it sends is feasible (the
    robot's own :meth:`Actuators.limit` of it changes nothing), and, with ``compensate``,
    planned for when it takes effect.

    The planner knows what the robot does not tell it: the commands it sent that have not
    taken effect yet (the latency) and the velocity they leave through the lag. From the
    observed state it predicts the state at the period the new command acts in, plans from
    there against the reference of that time (the horizon shifted by the latency, its last
    pose held), where accelerations are limited makes the command at the chosen pose with
    the input's rate paid (rate_control.py: the paper's MPC asks for the whole correction
    at once and overshoots), and leads the lag (the command that makes the velocity reach
    the plan's in one period, limited like any other).
    """

    def __init__(
        self,
        actuators: Actuators,
        kinematics: RobotKinematics,
        weights: CostWeights,
        lanes: int,
        dt_s: float,
        compensate: bool,
        score_error: ScoreError = ScoreError.CANDIDATE,
    ) -> None:
        actuators.check_fits(kinematics.robot)
        self.actuators, self.kinematics, self.dt_s = actuators, kinematics, dt_s
        self.weights, self.score_error = weights, score_error
        self.compensate = compensate
        self.motion = Motion(actuators, lanes, dt_s, kinematics.n_input)

    def plan_from(
        self, obs: Observation, horizon: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Base, θ and horizon to plan from: observed, or predicted for the command's time."""
        if not self.compensate or not self.actuators.latency_steps:
            return obs.base_xy, obs.theta, horizon
        base, theta = obs.base_xy, obs.theta
        for velocity in self.motion.ahead():
            base, theta, _ = integrate(self.kinematics, base, theta, velocity, self.dt_s)
        d = min(self.actuators.latency_steps, horizon.shape[1] - 1)
        shifted = np.concatenate([horizon[:, d:], np.repeat(horizon[:, -1:], d, axis=1)], axis=1)
        return base, theta, shifted

    def metric(self, theta0: FloatArray) -> FloatArray:
        """R + BᵀQB at θ₀ (lanes, 9, 9): the one-step cost of a command's deviation."""
        B = self.kinematics.evaluate(theta0, self.dt_s).B
        return self.weights.R + np.swapaxes(B, 1, 2) @ (self.weights.Q @ B)

    def rate_aware(
        self, base0: FloatArray, theta0: FloatArray, horizon: FloatArray, theta_bar: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The command and its MPC input at the chosen poses θ̄ with the input's rate paid
        (rate_control.py): u*(0) from the velocity in effect when it acts, plus the pose
        change (θ̄ − θ₀)/τ, as the planner's own command is made."""
        assert self.actuators.acceleration is not None
        before = self.motion.before_effect()
        at = theta_bar if self.score_error is ScoreError.CANDIDATE else theta0
        ee = self.kinematics.ee_pose(base0, at)
        B = self.kinematics.evaluate(theta_bar, self.dt_s).B
        W = rate_weight(self.actuators.acceleration, self.dt_s)
        u_mpc = rate_aware_input(
            B, pose_error(ee, horizon[:, 0]), reference_steps(horizon), before,
            self.weights.Q, self.weights.R, W,
        )  # fmt: skip
        u = u_mpc.copy()
        u[:, self.kinematics.translation_inputs :] += (theta_bar - theta0) / self.dt_s
        return u, u_mpc

    def command(
        self,
        u: FloatArray,
        u_mpc: FloatArray,
        obs: Observation,
        start: tuple[FloatArray, FloatArray, FloatArray],
        theta_bar: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """The feasible command to send for the plan (its command ``u``, MPC input ``u_mpc``,
        chosen poses θ̄, made from ``start`` = :meth:`plan_from`'s base, θ₀ and horizon), and
        the MPC input it carries; remembered. With the compensation and limited
        accelerations the command is made again with the input's rate paid
        (:meth:`rate_aware`). Feasible in the metric of the plan's one-step cost R + BᵀQB,
        so that where one actuator cannot follow the others make up for it."""
        base0, theta0, horizon = start
        if self.compensate and self.actuators.acceleration is not None:
            u, u_mpc = self.rate_aware(base0, theta0, horizon, theta_bar)
        gain = self.actuators.lag_gain(self.dt_s)
        if self.compensate and gain < 1.0:
            before = self.motion.before_effect()
            u = before + (u - before) / gain
        limited = self.actuators.nearest(
            u, self.metric(theta0), obs.u_executed, obs.theta, self.kinematics.limits, self.dt_s
        )
        self.motion.advance(limited)
        return limited, u_mpc


#: A lane group: one algorithm's planner and the lanes it plans for.
LaneGroup = tuple[Planner, slice | NDArray[np.intp]]


def run_lanes(
    groups: Sequence[LaneGroup],
    world: World,
    weights: CostWeights,
    candidate_noise: FloatArray,
    scorer: Scorer | None = None,
    on_step: Callable[[int, list[Plan]], None] | None = None,
    actuators: Actuators = IDEAL,
    compensate: bool = True,
) -> ClosedLoopResult:
    """The closed loop of a batch of lanes, every algorithm's lanes planned in one call.

    Args:
        groups: Each algorithm's planner and its lanes (together: every lane once).
        world: What executes and what is observed.
        weights: The true cost's Q, R and κ (Σ plays no part in C_total).
        candidate_noise: (lanes, T−1, N−1, 8) the lanes' candidate draws.
        scorer: Who scores candidate sets (every group's planner's own by default).
        on_step: Called after each step with its plans (progress, records).
        actuators: The robot's actuators (the world applies them; the planner keeps its
            commands within them, :class:`ActuatorMirror`). Ideal: nothing is changed.
        compensate: Plan for the time a command takes effect (latency, lag).
    """
    scorer = scorer or groups[0][0].scorer
    lanes, steps = candidate_noise.shape[:2]
    planner0 = groups[0][0]
    mirror = None if actuators.ideal else ActuatorMirror(
        actuators, planner0.kinematics, weights, lanes, planner0.config.dt_s, compensate,
        planner0.config.score_error,
    )  # fmt: skip
    obs = world.start()
    ee = np.empty((lanes, steps + 1, 6))
    bases = np.empty((lanes, steps + 1, 2))
    thetas = np.empty((lanes, steps + 1, obs.theta.shape[1]))
    references = np.empty((lanes, steps + 1, 6))
    ee[:, 0], thetas[:, 0], references[:, 0] = obs.ee_pose, obs.theta, obs.human
    bases[:, 0] = obs.base_xy
    costs = np.zeros((4, lanes, steps))  # tracking, MPC input, pose, executed input
    commands = np.empty((lanes, steps, planner0.kinematics.n_input))
    plan_seconds = np.empty(steps)
    sources: list[dict[str, int]] = []
    limits = planner0.kinematics.limits
    at_cap = np.empty((lanes, steps), dtype=np.bool_)
    for t in range(steps):
        horizon = world.horizon(t, references[:, : t + 1])
        started = time.perf_counter()
        base0, theta0 = obs.base_xy, obs.theta
        if mirror is not None:
            base0, theta0, horizon = mirror.plan_from(obs, horizon)
        u, plans = plan_lanes(groups, scorer, base0, theta0, horizon, candidate_noise[:, t], t)
        theta_bar, u_mpc = np.empty_like(obs.theta), np.empty_like(u)
        for (_, group), plan in zip(groups, plans, strict=True):
            theta_bar[group], u_mpc[group] = plan.theta_bar, plan.u_mpc
        if mirror is not None:
            u, u_mpc = mirror.command(u, u_mpc, obs, (base0, theta0, horizon), theta_bar)
        plan_seconds[t] = time.perf_counter() - started
        commands[:, t] = u
        nxt = world.step(t, u)
        ee[:, t + 1], thetas[:, t + 1], references[:, t + 1] = nxt.ee_pose, nxt.theta, nxt.human
        bases[:, t + 1] = nxt.base_xy
        at_cap[:, t] = (np.abs(nxt.u_executed) >= CAP_FRACTION * limits.u_max).any(axis=1)
        costs[:, :, t] = transition_costs(
            weights, nxt.ee_pose, nxt.human, u_mpc, theta_bar, theta0, nxt.u_executed
        )
        step_sources: Counter[str] = Counter()
        for plan in plans:
            step_sources.update(plan.sources)
        sources.append(dict(step_sources))
        if on_step is not None:
            on_step(t, plans)
        obs = nxt
    tracking, mpc_input, pose, executed_input = costs.sum(axis=2)
    step_cost = costs[:3].sum(axis=0)
    return ClosedLoopResult(
        cost_total=step_cost.sum(axis=1),
        cost_total_executed=tracking + executed_input + pose,
        tracking_cost=tracking,
        input_cost=mpc_input,
        executed_input_cost=executed_input,
        pose_cost=pose,
        step_cost=step_cost,
        ee_poses=ee,
        bases=bases,
        thetas=thetas,
        references=references,
        commands=commands,
        plan_seconds=plan_seconds,
        sources=sources,
        saturated=at_cap | limits.at_position_limit(thetas[:, 1:]),
    )


def run_closed_loop(
    kinematics: RobotKinematics,
    config: PlannerConfig,
    r_tilde: FloatArray,
    theta_start: FloatArray,
    randomness: TrialRandomness,
    horizon_source: HorizonSource | None = None,
    backend: Backend | None = None,
    actuators: Actuators = IDEAL,
    compensate: bool = True,
    human: FloatArray | None = None,
) -> ClosedLoopResult:
    """Run a batch of trials of one algorithm along the nominal trajectory ``r_tilde``.

    Args:
        kinematics: The robot model.
        config: Algorithm 1's configuration (variant, weights, horizon...).
        r_tilde: (T, 6) nominal trajectory; r_tilde[0] should be the EE pose at
            ``theta_start`` with the base at the origin.
        theta_start: (8,) initial θ; the base starts at (0, 0).
        randomness: Per-trial draws (:func:`~cotransport.numerics.human.trial_randomness`).
        horizon_source: Horizon provider; nominal (:class:`NominalHorizon`) by default.
        backend: What executes the commands, behind ``actuators`` already where they are
            not ideal (``make_backend``); by default the exact kinematics behind them.
        actuators, compensate: As :func:`run_lanes`.
        human: (trials, T, 6) the handle each trial's human leads along; by default the
            simulated one, r̃ + D·cumsum(ϖ) of ``randomness``'s disturbance.
    """
    world = SimulatedWorld(
        kinematics,
        backend or make_backend("kinematic", kinematics, config.dt_s, actuators),
        realized_reference(r_tilde, randomness.disturbance) if human is None else human,
        theta_start,
        horizon_source or NominalHorizon(r_tilde, config.reference_steps),
    )
    planner = Planner(kinematics, config)
    return run_lanes(
        [(planner, slice(None))],
        world,
        config.weights,
        randomness.candidate_noise,
        actuators=actuators,
        compensate=compensate,
    )
