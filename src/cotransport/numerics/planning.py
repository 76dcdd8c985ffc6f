"""Algorithm 1: disturbance-aware MPC with pose optimization, one control step.

Each step: build the candidate set Θ = {θ₀} ∪ samples around θ₀, compute B(θ̄) and the
expected horizon cost J*(θ̄) of every candidate with Theorem 1, keep the best θ̄*, and apply
u = u*(0) + ū with ū = (θ̄* − θ₀)/τ on the arm and heading (the paper fuses the pose change
and the first MPC input into one command).

Which e₀ scores a candidate: the paper keeps e₀ = s₀ − r(0) for every candidate, although a
pose change moves the EE unless it lies in the null space of J. By default
(``score_error="candidate"``) a candidate is scored from the EE pose it would actually have,
e₀ = f(θ̄) − r(0), so a pose that shifts the gripper away from the human pays for it;
``"current"`` reproduces the paper's choice.

All functions take a leading trial axis, so independent trials advance in one call.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from cotransport.checks import FloatArray, finite_float, positive_int
from cotransport.errors import GimbalLockError, ParameterError, UnknownNameError
from cotransport.numerics import _kernels
from cotransport.numerics.candidates import (
    Adapt,
    CandidateDesign,
    Sampling,
    null_space,
    project_on_null_space,
    reference_turn,
)
from cotransport.numerics.dare import CostWeights, _solve, reference_steps
from cotransport.numerics.kinematics import (
    GIMBAL_LOCK_MARGIN_RAD,
    N_INPUT,
    RobotKinematics,
)
from cotransport.numerics.lookahead import Lookahead
from cotransport.numerics.pose import ANGLES, wrap_angle


class Variant(StrEnum):
    """The algorithms compared in the paper's Table I."""

    PO_HU = "PO-HU"  # pose optimization every step, human uncertainty in J*
    PPO_HU = "pPO-HU"  # pose optimization every `period` steps
    NPO_HU = "NPO-HU"  # no pose optimization (equivalent to NPO-NHU, paper Sec. V)
    PO_NHU = "PO-NHU"  # pose optimization scoring with Σ = 0

    @classmethod
    def parse(cls, name: str) -> Variant:
        try:
            return cls(name)
        except ValueError:
            raise UnknownNameError("variant", name, [v.value for v in cls]) from None


class ScoreError(StrEnum):
    """Which e₀ a candidate's J* starts from (module docstring)."""

    CANDIDATE = "candidate"
    CURRENT = "current"

    @classmethod
    def parse(cls, name: str) -> ScoreError:
        try:
            return cls(name)
        except ValueError:
            raise UnknownNameError("score_error", name, [v.value for v in cls]) from None


@dataclass(frozen=True)
class PlannerConfig:
    """Configuration of Algorithm 1. The defaults are the paper's (12 random candidates,
    ρ = 0.05, greedy, H = 8, τ = 0.1 s), but for ``score_error`` (ours, ``candidate``; the
    paper's is ``current``): a run's configuration comes from
    :meth:`cotransport.spec.RunSpec.planner_config`, whose defaults (ours, labelled) every
    command line, the API and the benchmarks share.

    Attributes:
        weights: Q, R, Σ, κ of the horizon cost.
        variant: PO-HU, pPO-HU, NPO-HU or PO-NHU.
        horizon: H, the MPC horizon in steps (paper: 3 predicted, 8 nominal).
        n_candidates: |Θ| including θ₀ (paper: 12).
        radius_rad: ρ, the largest change of one coordinate of θ in a sample (rad). With
            τ = 0.1 s the pose change alone asks up to ρ/τ rad/s of a joint.
        sampling: ``random`` (paper) or ``nullspace``.
        design: How Θ is drawn and its best pose chosen (numerics/candidates.py); None:
            ``sampling`` at ``radius_rad``, greedy.
        period: pPO-HU optimizes the pose every ``period`` steps (paper: 5).
        dt_s: τ, the control period (s).
        score_error: ``candidate`` or ``current`` (module docstring).
    """

    weights: CostWeights
    variant: Variant = Variant.PO_HU
    horizon: int = 8
    n_candidates: int = 12
    radius_rad: float = 0.05
    sampling: Sampling = Sampling.RANDOM
    period: int = 5
    dt_s: float = 0.1
    score_error: ScoreError = ScoreError.CANDIDATE
    design: CandidateDesign | None = None
    scoring_weights: CostWeights = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.weights, CostWeights):
            raise ParameterError("weights", "a CostWeights", type(self.weights).__name__)
        set_(self, "variant", Variant.parse(self.variant))
        set_(self, "sampling", Sampling.parse(self.sampling))
        set_(self, "score_error", ScoreError.parse(self.score_error))
        set_(self, "horizon", positive_int(self.horizon, "horizon"))
        set_(self, "n_candidates", positive_int(self.n_candidates, "n_candidates"))
        set_(self, "period", positive_int(self.period, "period"))
        set_(self, "radius_rad", finite_float(self.radius_rad, "radius_rad", minimum=0.0))
        set_(self, "dt_s", finite_float(self.dt_s, "dt_s", minimum=0.0, strict=True))
        if self.design is None:
            set_(self, "design", CandidateDesign.single(self.sampling, self.radius_rad))
        elif not isinstance(self.design, CandidateDesign):
            raise ParameterError("design", "a CandidateDesign", type(self.design).__name__)
        blind = self.variant is Variant.PO_NHU
        set_(self, "scoring_weights", self.weights.without_uncertainty() if blind else self.weights)

    @property
    def reference_steps(self) -> int:
        """Steps of reference ahead a step reads: H, and one more for each further step of
        a look-ahead's sequences."""
        assert self.design is not None
        return self.horizon + self.design.lookahead - 1

    def optimizes_at(self, step: int) -> bool:
        """Whether the pose is optimized at control step ``step``."""
        if self.variant is Variant.NPO_HU or self.n_candidates == 1:
            return False
        return self.variant is not Variant.PPO_HU or step % self.period == 0


class Plan(NamedTuple):
    """One control step for a batch of trials."""

    u: FloatArray  # (trials, 9) the command, within the speed and position limits
    u_mpc: FloatArray  # (trials, 9) the MPC's input u*(0) at θ̄*, before the pose change
    theta_bar: FloatArray  # (trials, 8) the selected pose θ̄*
    candidates: FloatArray  # (trials, N, 8) the candidate set Θ (index 0 is θ₀)
    costs: FloatArray  # (trials, N) J* per candidate; inf where refused (gimbal lock)
    best: NDArray[np.intp]  # (trials,) index of θ̄* in the candidate set
    sources: dict[str, int]  # who scored how many of the candidates ("local": the planner)
    faults: dict[str, str] = {}  # noqa: RUF012 - never mutated; scorer -> why it was excluded


class CandidateScores(NamedTuple):
    """Algorithm 1, lines 4-8, for candidate sets of several trials."""

    cost: FloatArray  # (trials, N) J*(θ̄); inf where refused (gimbal lock)
    u0: FloatArray  # (trials, N, 9) u*(0) of each candidate
    ee_pose: FloatArray  # (trials, N, 6) world EE pose f(θ̄) with the base where it is
    gimbal_locked: NDArray[np.bool_]  # (trials, N)


#: The kernel's gimbal-lock test: |cos(pitch)| below sin(margin).
_SIN_LOCK_MARGIN = float(np.sin(GIMBAL_LOCK_MARGIN_RAD))


def score_candidates(
    kinematics: RobotKinematics,
    weights: CostWeights,
    candidates: FloatArray,
    base_xy: FloatArray,
    theta0: FloatArray,
    r_horizon: FloatArray,
    dt_s: float,
    score_error: ScoreError = ScoreError.CANDIDATE,
) -> CandidateScores:
    """J* and u*(0) of every candidate, in one compiled pass (B(θ̄), e₀, κ‖θ̄ − θ₀‖², DARE).

    Args:
        kinematics: The robot model.
        weights: Q, R, Σ, κ (Σ = 0 for PO-NHU).
        candidates: (trials, N, 8) candidate poses θ̄.
        base_xy: (trials, 2) base positions (m).
        theta0: (trials, 8) current poses.
        r_horizon: (trials, H+1, 6) horizon reference, r(0) the observed one.
        dt_s: τ (s).
        score_error: Which e₀ scores a candidate (module docstring).
    """
    if kinematics.translation_inputs != 1:
        return _score_in_numpy(
            kinematics, weights, candidates, base_xy, theta0, r_horizon, dt_s, score_error
        )
    trials, n = candidates.shape[:2]
    H = r_horizon.shape[1] - 1
    cost = np.empty((trials, n))
    u0 = np.empty((trials, n, kinematics.n_input))
    pose = np.empty((trials, n, 6))
    locked = np.empty((trials, n), dtype=np.bool_)  # the kernel writes 0 or 1
    _kernels.evaluate(
        *kinematics.chain, kinematics.n_theta, trials * n, n, H,
        np.ascontiguousarray(candidates), np.ascontiguousarray(base_xy),
        np.ascontiguousarray(theta0), np.ascontiguousarray(r_horizon),
        int(score_error is ScoreError.CURRENT), float(dt_s), _SIN_LOCK_MARGIN,
        weights.kappa, weights.Q, weights.R_inv, weights.S, cost, u0, pose, locked,
    )  # fmt: skip
    return CandidateScores(cost, u0, pose, locked)


def _score_in_numpy(
    kinematics: RobotKinematics,
    weights: CostWeights,
    candidates: FloatArray,
    base_xy: FloatArray,
    theta0: FloatArray,
    r_horizon: FloatArray,
    dt_s: float,
    score_error: ScoreError,
) -> CandidateScores:
    """:func:`score_candidates`' pass for a base the fused kernel does not take (its u is
    [v, η, arm]): B(θ̄) and the poses by the kinematics, then the same DARE kernel."""
    ev = kinematics.evaluate(candidates, dt_s)  # (trials, N, 6), (trials, N, 6, m)
    pose = ev.ee_pose_xi.copy()
    pose[..., :2] += base_xy[:, None]
    at = kinematics.ee_pose(base_xy, theta0)[:, None] if score_error is ScoreError.CURRENT else pose
    e0 = np.broadcast_to(at - r_horizon[:, None, 0], pose.shape).copy()
    e0[..., ANGLES] = wrap_angle(e0[..., ANGLES])
    terminal = weights.kappa * np.sum((candidates - theta0[:, None]) ** 2, axis=-1)
    d = reference_steps(np.array(r_horizon, dtype=np.float64))[:, None]  # (trials, 1, H, 6)
    solution = _solve(ev.B, d, e0, weights, terminal, candidates.shape[:2])
    cost = np.where(ev.gimbal_locked, np.inf, solution.cost)
    return CandidateScores(cost, solution.u0, pose, ev.gimbal_locked)


class Block(NamedTuple):
    """One scoring problem: the candidate sets of k trials that share weights and H."""

    weights: CostWeights  # Q, R, Σ, κ the candidates are scored with (Σ = 0 for PO-NHU)
    candidates: FloatArray  # (k, n, 8) candidate poses θ̄, θ₀ first
    base_xy: FloatArray  # (k, 2) base positions (m, world)
    theta0: FloatArray  # (k, 8) current poses
    r_horizon: FloatArray  # (k, H+1, 6) horizon references
    dt_s: float
    score_error: ScoreError

    def rows(self, rows: slice | NDArray[np.intp]) -> Block:
        """The same problem for some of its trials."""
        return self._replace(
            candidates=self.candidates[rows],
            base_xy=self.base_xy[rows],
            theta0=self.theta0[rows],
            r_horizon=self.r_horizon[rows],
        )


class BlockScores(NamedTuple):
    """What a scorer returns for one block.

    ``u0`` is there only where the candidates were scored in this process; a command is
    never taken from elsewhere (the planner computes the winner's u*(0) itself).
    ``origin`` says who scored each candidate, as an index into ``origins``.
    """

    costs: FloatArray  # (k, n) J*; +inf where refused (gimbal lock)
    u0: FloatArray | None  # (k, n, 9) u*(0), or None
    origin: NDArray[np.intp]  # (k, n) index into origins
    origins: tuple[str, ...]


LOCAL = "local"


class Scorer(Protocol):
    """Scores blocks of candidate sets: in this process, or spread over pose workers."""

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]: ...

    def fault(self, origin: str, reason: str) -> None:
        """A cost from ``origin`` disagreed with the planner's own evaluation."""
        ...


class LocalScorer:
    """:func:`score_candidates` in this process, block by block."""

    def __init__(self, kinematics: RobotKinematics) -> None:
        self.kinematics = kinematics

    def score(self, block: Block) -> CandidateScores:
        return score_candidates(self.kinematics, *block)

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]:
        out = []
        for block in blocks:
            scores = self.score(block)
            origin = np.zeros(scores.cost.shape, dtype=np.intp)
            out.append(BlockScores(scores.cost, scores.u0, origin, (LOCAL,)))
        return out

    def fault(self, origin: str, reason: str) -> None:
        raise AssertionError(f"the planner disagrees with itself: {reason}")  # a bug


#: A remote J* must equal the planner's own evaluation of the same pose to this (relative).
COST_TOLERANCE = 1e-9
#: Costs from elsewhere: besides every winner, one random candidate of one trial in this
#: many (drawn at random each step) is scored again here.
SPOT_EVERY = 16


def _scored_by(origin: NDArray[np.intp], origins: tuple[str, ...]) -> dict[str, int]:
    """How many candidates each of ``origins`` scored, by ``origin`` (indices into it);
    only those that scored some, in the order of ``origins``."""
    if len(origins) == 1:  # one scorer (this process, or one worker): no counting
        return {origins[0]: origin.size} if origin.size else {}
    counts = np.bincount(origin.reshape(-1), minlength=len(origins))
    return {name: int(c) for name, c in zip(origins, counts.tolist(), strict=True) if c}


class Planner:
    """Algorithm 1 on the Fetch model for one algorithm; stateless between steps.

    Args:
        kinematics: The robot model.
        config: Algorithm 1's settings.
        scorer: Who evaluates the candidates; in this process by default.
    """

    def __init__(
        self, kinematics: RobotKinematics, config: PlannerConfig, scorer: Scorer | None = None
    ) -> None:
        self.kinematics = kinematics
        self.config = config
        self.local = LocalScorer(kinematics)
        self.scorer = scorer or self.local
        self._spot = np.random.default_rng()  # which extra candidate is checked: not results

    @property
    def design(self) -> CandidateDesign:
        assert self.config.design is not None  # PlannerConfig sets it
        return self.config.design

    def candidate_set(
        self, theta0: FloatArray, noise: FloatArray | None, scale: FloatArray | None = None
    ) -> FloatArray:
        """Θ for each trial, (trials, N, 8): θ₀ first, then samples inside the joint limits.

        Args:
            theta0: (trials, 8) current poses.
            noise: (trials, N−1, 8) uniform draws in [−1, 1] from the trial's seeded
                generator, or None for Θ = {θ₀}.
            scale: (trials,) the factor of the design's radii (:meth:`radius_scale`); None:
                1.
        """
        if noise is None:
            return theta0[:, None, :].copy()
        legacy = self.design.legacy
        if legacy is not None:  # drawn as before designs had parts, to the bit
            offsets = self.design.parts[0].radius_rad * noise
            if legacy is Sampling.NULLSPACE:
                offsets = self._project_on_null_space(theta0, offsets)
        else:
            null = self._null_space(theta0) if self.design.needs_null_space else None
            offsets = self.design.offsets(
                noise, null, np.ones(len(theta0)) if scale is None else scale
            )
            if self.design.margin_rad:
                offsets = self._keep_margin(theta0, offsets)
        trials, samples, nq = offsets.shape
        limits = self.kinematics.limits
        candidates = np.empty((trials, samples + 1, nq))
        _kernels.candidate_sets(
            nq, trials, samples, np.ascontiguousarray(theta0, dtype=np.float64),
            np.ascontiguousarray(offsets, dtype=np.float64), limits.theta_lower,
            limits.theta_upper, candidates,
        )  # fmt: skip
        return candidates  # θ₀, then θ₀ + offsets within the limits (Limits.clip_theta)

    def _keep_margin(self, theta0: FloatArray, offsets: FloatArray) -> FloatArray:
        """Offsets shortened so that no candidate takes a joint deeper into the band of
        the design's margin inside its position limits than θ₀ already is."""
        limits, margin = self.kinematics.limits, self.design.margin_rad
        low = np.minimum(theta0, limits.theta_lower + margin)[:, None]  # -inf stays -inf
        high = np.maximum(theta0, limits.theta_upper - margin)[:, None]
        return np.clip(theta0[:, None] + offsets, low, high) - theta0[:, None]

    def _null_space(self, theta0: FloatArray) -> FloatArray:
        """(trials, n − 6, n) orthonormal rows spanning the null space of J(θ₀) (6 × n, rank
        6), J the arm's and heading's columns of B (the base's translation left out)."""
        B = self.kinematics.evaluate(theta0, 1.0).B
        return null_space(B[..., self.kinematics.translation_inputs :])

    def _project_on_null_space(self, theta0: FloatArray, offsets: FloatArray) -> FloatArray:
        """Keep each offset's norm, turn it into the null space of J(θ₀) (6 x 8, rank 6)."""
        return project_on_null_space(self._null_space(theta0), offsets)

    def ranking(self, candidates: FloatArray, costs: FloatArray) -> FloatArray:
        """What the candidates (..., 8) are ranked by: J* ``costs`` (...), with the design's
        charge for poses near the position limits."""
        if not self.design.limit_weight:
            return costs
        limits = self.kinematics.limits
        return costs + self.design.limit_cost(candidates, limits.theta_lower, limits.theta_upper)

    def radius_scale(
        self, base_xy: FloatArray, theta0: FloatArray, r_horizon: FloatArray
    ) -> FloatArray | None:
        """The factor (trials,) of the design's radii this step, None where it adapts to
        nothing."""
        design = self.design
        if design.adapt is Adapt.NONE:
            return None
        error = self.kinematics.ee_pose(base_xy, theta0)[:, :3] - r_horizon[:, 0, :3]
        return design.scale(np.linalg.norm(error, axis=1), reference_turn(r_horizon))

    def block(
        self,
        base_xy: FloatArray,
        theta0: FloatArray,
        r_horizon: FloatArray,
        noise: FloatArray | None,
        step: int,
    ) -> Block:
        """Algorithm 1, line 3: the step's candidate sets as a scoring block (its horizon
        r(0..H) of ``r_horizon``, which may reach further for a look-ahead)."""
        cfg = self.config
        r_horizon = r_horizon[:, : cfg.horizon + 1]
        optimizes = cfg.optimizes_at(step)
        scale = self.radius_scale(base_xy, theta0, r_horizon) if optimizes else None
        candidates = self.candidate_set(theta0, noise if optimizes else None, scale)
        return Block(
            cfg.scoring_weights, candidates, base_xy, theta0, r_horizon, cfg.dt_s, cfg.score_error
        )

    def select(
        self,
        block: Block,
        scores: BlockScores,
        scorer: Scorer,
        best: NDArray[np.intp] | None = None,
    ) -> Plan:
        """Algorithm 1, lines 9-11: the cheapest pose of each trial and the command (or the
        poses ``best`` indexes, a look-ahead's choice).

        Costs that came from elsewhere only rank the candidates: the winner's J* and u*(0)
        are computed here, and so are a random candidate of one trial in
        :data:`SPOT_EVERY` (a scorer that keeps inflating the costs of good poses is caught
        at some step; a lie now and then about a candidate not checked can change which
        pose wins, never the command's J* or u*(0)) and θ₀ wherever its cost is claimed
        infinite. A scorer whose cost of any of them disagrees is reported to ``scorer`` as
        a fault and the trial scored again here.

        Raises:
            GimbalLockError: The current pose θ₀ of some trial is at gimbal lock.
        """
        costs, u0 = np.array(scores.costs, dtype=np.float64), scores.u0  # a copy
        faults: dict[str, str] = {}
        best = costs.argmin(axis=1) if best is None else np.array(best, dtype=np.intp)
        wrong = None
        if u0 is None:  # (k, 1, 9): the winners' own
            u0, wrong = self._check(block, scores, costs, best, scorer, faults)
        cfg, theta0, limits = self.config, block.theta0, self.kinematics.limits
        (k, n), nq = costs.shape, theta0.shape[1]
        theta_bar, u0_best, u = np.empty((k, nq)), np.empty((k, nq + 1)), np.empty((k, nq + 1))
        # an omnidirectional base's vx aside, the rest [vy, η, arm] as [v, η, arm]
        vx = self.kinematics.translation_inputs == 2
        u_max = limits.u_max[1:] if vx else limits.u_max
        # θ̄* and u*(0) of the winners, u = u*(0) + (θ̄* − θ₀)/τ within the limits
        # (Limits.clip_command), and θ₀'s refusals, in one compiled pass over the trials
        refused = _kernels.command(
            nq, k, n, u0.shape[1], costs, best, np.ascontiguousarray(block.candidates),
            np.ascontiguousarray(u0[..., 1:] if vx else u0, dtype=np.float64),
            np.ascontiguousarray(theta0, dtype=np.float64), limits.theta_lower,
            limits.theta_upper, np.ascontiguousarray(u_max), float(cfg.dt_s), theta_bar,
            u0_best, u,
        )  # fmt: skip
        if vx:
            vx_best = u0[np.arange(k), best if u0.shape[1] == n else 0, :1]
            top = limits.u_max[0]
            u0_best = np.concatenate([vx_best, u0_best], axis=1)
            u = np.concatenate([np.nan_to_num(np.clip(vx_best, -top, top), nan=0.0), u], axis=1)
        if refused:  # θ₀ itself at gimbal lock
            pitch = self.kinematics.evaluate(theta0, cfg.dt_s).ee_pose_xi[:, 4]
            raise GimbalLockError(
                float(pitch[~np.isfinite(costs[:, 0])][0]), GIMBAL_LOCK_MARGIN_RAD
            )
        sources = _scored_by(scores.origin, scores.origins)
        if wrong is not None:
            sources[LOCAL] = sources.get(LOCAL, 0) + len(wrong) * costs.shape[1]
        return Plan(u, u0_best, theta_bar, block.candidates, costs, best, sources, faults)

    def _check(
        self,
        block: Block,
        scores: BlockScores,
        costs: FloatArray,
        best: NDArray[np.intp],
        scorer: Scorer,
        faults: dict[str, str],
    ) -> tuple[FloatArray, NDArray[np.intp] | None]:
        """:meth:`select`'s check of costs from elsewhere: the winners' u*(0) (k, 1, 9) and
        the trials scored again here (None: none was), whose ``costs`` and ``best`` it
        updates."""
        # The winners (their u*(0) makes the command) and one random candidate in every
        # SPOT_EVERY trials, drawn at random, as the rows of one block of one candidate;
        # θ₀ too wherever its cost is claimed infinite (a run would end at gimbal lock).
        k, n = costs.shape
        # uniform rows and columns from one draw (Generator.integers costs ten times more)
        spots = self._spot.random((2, -(-k // SPOT_EVERY)))  # repeats: harmless
        locked = np.nonzero(~np.isfinite(costs[:, 0]))[0]
        at_rows = np.concatenate([np.arange(k), (spots[0] * k).astype(np.intp), locked])
        at_cols = np.concatenate([best, (spots[1] * n).astype(np.intp), np.zeros_like(locked)])
        checked = block._replace(
            candidates=block.candidates[at_rows, at_cols, None],
            base_xy=block.base_xy[at_rows],
            theta0=block.theta0[at_rows],
            r_horizon=block.r_horizon[at_rows],
        )
        own = self.local.score(checked)
        mine, claimed = own.cost[:, 0], costs[at_rows, at_cols]
        # not np.isclose (ten times slower on so few numbers); equal infinities agree
        with np.errstate(invalid="ignore"):  # inf - inf
            close = np.abs(mine - claimed) <= COST_TOLERANCE * (1.0 + np.abs(mine))
        disagree = ~((close & np.isfinite(mine)) | (mine == claimed))
        u0_best = own.u0[:k]  # (k, 1, 9)
        if not np.count_nonzero(disagree):
            return u0_best, None
        for i in np.flatnonzero(disagree):
            who = scores.origins[scores.origin[at_rows[i], at_cols[i]]]
            faults[who] = f"J* {claimed[i]!r} where the planner finds {mine[i]!r}"[:200]
            scorer.fault(who, faults[who])
        wrong = np.unique(at_rows[disagree])  # sorted
        again = self.local.score(block.rows(wrong))  # the wrong trials' sets, scored here
        costs[wrong] = again.cost
        best[wrong] = np.argmin(again.cost, axis=1)
        u0_best[wrong, 0] = again.u0[np.arange(len(wrong)), best[wrong]]
        return u0_best, wrong

    def plan(
        self,
        base_xy: FloatArray,
        theta0: FloatArray,
        r_horizon: FloatArray,
        noise: FloatArray | None,
        step: int,
    ) -> Plan:
        """Run Algorithm 1 for every trial.

        Args:
            base_xy: (trials, 2) base positions (m, world).
            theta0: (trials, 8) current θ.
            r_horizon: (trials, H+1, 6) the reference r(0..H) expected over the horizon,
                r(0) being the currently observed one.
            noise: (trials, N−1, 8) uniform draws in [−1, 1] (see :meth:`candidate_set`);
                ignored at steps that do not optimize the pose.
            step: Control step index (pPO-HU optimizes at multiples of ``period``).

        Raises:
            GimbalLockError: The current pose θ₀ of some trial is at gimbal lock.
        """
        return plan_groups(
            [(self, slice(None))], self.scorer, base_xy, theta0, r_horizon, noise, step
        )[0]


def plan_lanes(
    groups: Sequence[tuple[Planner, slice | NDArray[np.intp]]],
    scorer: Scorer,
    base_xy: FloatArray,
    theta0: FloatArray,
    r_horizon: FloatArray,
    noise: FloatArray | None,
    step: int,
) -> tuple[FloatArray, list[Plan]]:
    """One control step for lanes of several algorithms: every group's candidate sets go to
    ``scorer`` in one call (one request per pose worker), each group then selects.

    A candidate set of θ₀ alone (NPO-HU, or pPO-HU between its optimizing steps) is scored
    here: its u*(0) is needed anyway, so sending it out would only add a round trip.

    Args:
        groups: (planner, its lanes) pairs; the lanes index the arrays below.
        scorer: Who scores the sets of more than one candidate.
        base_xy, theta0, r_horizon, noise: as :meth:`Planner.plan`, for every lane.

    Returns:
        u (lanes, 9), the command of every lane, and each group's plan.
    """
    plans = plan_groups(groups, scorer, base_xy, theta0, r_horizon, noise, step)
    u = np.empty((len(theta0), groups[0][0].kinematics.n_input if groups else N_INPUT))
    for (_, lanes), plan in zip(groups, plans, strict=True):
        u[lanes] = plan.u
    return u, plans


def plan_groups(
    groups: Sequence[tuple[Planner, slice | NDArray[np.intp]]],
    scorer: Scorer,
    base_xy: FloatArray,
    theta0: FloatArray,
    r_horizon: FloatArray,
    noise: FloatArray | None,
    step: int,
) -> list[Plan]:
    """:func:`plan_lanes` without the commands put together: each group's plan."""
    blocks = [
        planner.block(
            base_xy[lanes], theta0[lanes], r_horizon[lanes],
            None if noise is None else noise[lanes], step,
        )
        for planner, lanes in groups
    ]  # fmt: skip
    remote = [i for i, b in enumerate(blocks) if b.candidates.shape[1] > 1]
    scores: dict[int, BlockScores] = dict(
        zip(remote, scorer([blocks[i] for i in remote]), strict=True)
    )
    looks = {
        i: Lookahead(
            groups[i][0], blocks[i], scores[i], noise[groups[i][1]],
            r_horizon[groups[i][1]], scorer,
        )
        for i in remote
        if noise is not None and groups[i][0].design.lookahead > 1
    }  # fmt: skip
    # each further step of every group's sequences in one call to the scorer
    while pending := {i: b for i, look in looks.items() if (b := look.next_block()) is not None}:
        for i, more in zip(pending, scorer(list(pending.values())), strict=True):
            looks[i].take(more)
    plans = []
    for i, ((planner, _), block) in enumerate(zip(groups, blocks, strict=True)):
        look, scored = looks.get(i), scores.get(i) or planner.local([block])[0]
        best = None if look is None else look.best
        if look is None and planner.design.limit_weight and i in scores:
            best = planner.ranking(block.candidates, scored.costs).argmin(axis=1)
        plan = planner.select(block, scored, scorer, best)
        if look is not None:
            sources = Counter(plan.sources) + look.sources
            plan = plan._replace(sources=dict(sources), faults={**look.faults, **plan.faults})
        plans.append(plan)
    return plans
