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

from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from cotransport.checks import FloatArray, finite_float, positive_int
from cotransport.errors import GimbalLockError, ParameterError, UnknownNameError
from cotransport.numerics import _kernels
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import (
    GIMBAL_LOCK_MARGIN_RAD,
    N_INPUT,
    N_THETA,
    FetchKinematics,
)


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


class Sampling(StrEnum):
    """How candidates are drawn around θ₀."""

    RANDOM = "random"  # paper: every coordinate of θ₀ moved by U(−ρ, ρ)
    NULLSPACE = "nullspace"  # the same draws projected on null(J(θ₀)), norm kept

    @classmethod
    def parse(cls, name: str) -> Sampling:
        try:
            return cls(name)
        except ValueError:
            raise UnknownNameError("sampling", name, [v.value for v in cls]) from None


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
    """Configuration of Algorithm 1.

    Attributes:
        weights: Q, R, Σ, κ of the horizon cost.
        variant: PO-HU, pPO-HU, NPO-HU or PO-NHU.
        horizon: H, the MPC horizon in steps (paper: 3 predicted, 8 nominal).
        n_candidates: |Θ| including θ₀ (paper: 12).
        radius_rad: ρ, the largest change of one coordinate of θ in a sample (rad). With
            τ = 0.1 s the pose change alone asks up to ρ/τ rad/s of a joint.
        sampling: ``random`` (paper) or ``nullspace``.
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
        blind = self.variant is Variant.PO_NHU
        set_(self, "scoring_weights", self.weights.without_uncertainty() if blind else self.weights)

    def optimizes_at(self, step: int) -> bool:
        """Whether the pose is optimized at control step ``step``."""
        if self.variant is Variant.NPO_HU or self.n_candidates == 1:
            return False
        return self.variant is not Variant.PPO_HU or step % self.period == 0


class Plan(NamedTuple):
    """One control step for a batch of trials."""

    u: FloatArray  # (trials, 9) the command, within the speed and position limits
    theta_bar: FloatArray  # (trials, 8) the selected pose θ̄*
    candidates: FloatArray  # (trials, N, 8) the candidate set Θ (index 0 is θ₀)
    costs: FloatArray  # (trials, N) J* per candidate; inf where refused (gimbal lock)
    best: NDArray[np.intp]  # (trials,) index of θ̄* in the candidate set


class CandidateScores(NamedTuple):
    """Algorithm 1, lines 4-8, for candidate sets of several trials."""

    cost: FloatArray  # (trials, N) J*(θ̄); inf where refused (gimbal lock)
    u0: FloatArray  # (trials, N, 9) u*(0) of each candidate
    ee_pose: FloatArray  # (trials, N, 6) world EE pose f(θ̄) with the base where it is
    gimbal_locked: NDArray[np.bool_]  # (trials, N)


def score_candidates(
    kinematics: FetchKinematics,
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
    trials, n = candidates.shape[:2]
    H = r_horizon.shape[1] - 1
    cost = np.empty((trials, n))
    u0 = np.empty((trials, n, N_INPUT))
    pose = np.empty((trials, n, 6))
    status = np.empty((trials, n), dtype=np.uint8)
    _kernels.evaluate(
        *kinematics.chain, N_THETA, trials * n, n, H,
        np.ascontiguousarray(candidates), np.ascontiguousarray(base_xy),
        np.ascontiguousarray(theta0), np.ascontiguousarray(r_horizon),
        int(score_error is ScoreError.CURRENT), float(dt_s), np.sin(GIMBAL_LOCK_MARGIN_RAD),
        weights.kappa, weights.Q, weights.R_inv, weights.S, cost, u0, pose, status,
    )  # fmt: skip
    return CandidateScores(cost, u0, pose, status.view(np.bool_))


class Selection(NamedTuple):
    """What a scorer returns: every candidate's J* and the best one's u*(0)."""

    costs: FloatArray  # (trials, N); inf where refused
    best: NDArray[np.intp]  # (trials,)
    u0: FloatArray  # (trials, 9) u*(0) of the best candidate


class Scorer(Protocol):
    """Scores candidate sets: in process, or spread over pose workers."""

    def __call__(
        self,
        weights: CostWeights,
        candidates: FloatArray,
        base_xy: FloatArray,
        theta0: FloatArray,
        r_horizon: FloatArray,
        dt_s: float,
        score_error: ScoreError,
    ) -> Selection: ...


class LocalScorer:
    """:func:`score_candidates` in this process."""

    def __init__(self, kinematics: FetchKinematics) -> None:
        self.kinematics = kinematics

    def __call__(
        self,
        weights: CostWeights,
        candidates: FloatArray,
        base_xy: FloatArray,
        theta0: FloatArray,
        r_horizon: FloatArray,
        dt_s: float,
        score_error: ScoreError,
    ) -> Selection:
        scores = score_candidates(
            self.kinematics, weights, candidates, base_xy, theta0, r_horizon, dt_s, score_error
        )
        best = np.argmin(scores.cost, axis=1)
        return Selection(scores.cost, best, scores.u0[np.arange(len(best)), best])


class Planner:
    """Algorithm 1 on the Fetch model; stateless between steps.

    Args:
        kinematics: The robot model.
        config: Algorithm 1's settings.
        scorer: Who evaluates the candidates; in this process by default.
    """

    def __init__(
        self, kinematics: FetchKinematics, config: PlannerConfig, scorer: Scorer | None = None
    ) -> None:
        self.kinematics = kinematics
        self.config = config
        self.scorer = scorer or LocalScorer(kinematics)

    def candidate_set(self, theta0: FloatArray, noise: FloatArray | None) -> FloatArray:
        """Θ for each trial, (trials, N, 8): θ₀ first, then samples inside the joint limits.

        Args:
            theta0: (trials, 8) current poses.
            noise: (trials, N−1, 8) uniform draws in [−1, 1] from the trial's seeded
                generator, or None for Θ = {θ₀}.
        """
        if noise is None:
            return theta0[:, None, :].copy()
        offsets = self.config.radius_rad * noise
        if self.config.sampling is Sampling.NULLSPACE:
            offsets = self._project_on_null_space(theta0, offsets)
        limits = self.kinematics.limits
        samples = limits.clip_theta(theta0[:, None, :] + offsets)
        return np.concatenate([theta0[:, None, :], samples], axis=1)

    def _project_on_null_space(self, theta0: FloatArray, offsets: FloatArray) -> FloatArray:
        """Keep each offset's norm, turn it into the null space of J(θ₀) (6 x 8, rank 6)."""
        J = self.kinematics.evaluate(theta0, 1.0).B[..., 1:]  # (trials, 6, 8)
        null = np.linalg.svd(J)[2][:, 6:, :]  # (trials, 2, 8), orthonormal rows
        projected = np.einsum("tki,tni->tnk", null, offsets) @ null  # (trials, N-1, 8)
        scale = np.linalg.norm(offsets, axis=-1, keepdims=True) / np.maximum(
            np.linalg.norm(projected, axis=-1, keepdims=True), 1e-300
        )
        return projected * scale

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
        cfg = self.config
        candidates = self.candidate_set(theta0, noise if cfg.optimizes_at(step) else None)
        chosen = self.scorer(
            cfg.scoring_weights, candidates, base_xy, theta0, r_horizon, cfg.dt_s, cfg.score_error
        )
        if not np.all(np.isfinite(chosen.costs[:, 0])):  # θ₀ itself refused
            pitch = self.kinematics.evaluate(theta0, cfg.dt_s).ee_pose_xi[:, 4]
            raise GimbalLockError(
                float(pitch[~np.isfinite(chosen.costs[:, 0])][0]), GIMBAL_LOCK_MARGIN_RAD
            )
        theta_bar = candidates[np.arange(len(theta0)), chosen.best]
        u = chosen.u0.copy()
        u[:, 1:] += (theta_bar - theta0) / cfg.dt_s
        u = self.kinematics.limits.clip_command(u, theta0, cfg.dt_s)
        return Plan(u, theta_bar, candidates, chosen.costs, chosen.best)
