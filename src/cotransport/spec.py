"""The run specification: every parameter of a run, declared once, validated once.

A :class:`RunSpec` is what a run is: which trajectory the human leads along, what the
planner tracks, the algorithms compared and their trials, the cost weights and Σ, Algorithm
1's settings, and the robot that executes. Each field carries its unit, limits and default;
where the paper fixes a value, that value is the default and the field says so. The HTTP
API's request body, the command lines (``cotransport run``, ``cotransport stack``,
``cotransport-planner run``), the Table I sweep (:class:`Experiment`) and the ``run_setup``
message are derived from it, so a new parameter is added here and where it acts.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Self

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cotransport.checks import FloatArray, symmetric_matrix
from cotransport.errors import ParameterError
from cotransport.numerics.actuators import PRESETS, Actuators
from cotransport.numerics.backends import BackendName
from cotransport.numerics.candidates import (
    DEFAULT_DESIGN,
    DESIGN_DOCS,
    DESIGNS,
    CandidateDesign,
    DesignName,
    Sampling,
)
from cotransport.numerics.closed_loop import HorizonSource, NominalHorizon
from cotransport.numerics.dare import NU, NX, CostWeights, SigmaConvention, sigma_from_q
from cotransport.numerics.human import check_recording, human_path
from cotransport.numerics.kinematics import N_INPUT, RobotKinematics
from cotransport.numerics.planning import PlannerConfig, ScoreError, Variant
from cotransport.numerics.robots import FETCH_ROBOT
from cotransport.numerics.trajectories import (
    MAX_PATH_POINTS,
    MAX_STEP_M,
    MAX_STEP_RAD,
    N_POINTS,
    PAPER_ROLE,
    PAPER_TRAJECTORIES,
    TrajectoryName,
    check_path,
    custom,
    trajectory,
)

#: The LSTM predicts at most this many steps (the shipped network's horizon).
PREDICTED_MAX_HORIZON = 10
#: The paper's horizons: H = 3 with the predicted reference, 8 with the nominal one.
PAPER_HORIZON = {"predicted": 3, "nominal": 8}
#: Largest seed: every integer up to 2⁵³ − 1 is exact in a double (JSON readers' numbers).
MAX_SEED = 2**53 - 1
#: Lanes × trajectory points that one setup may ask of a robot side or predictor: each
#: keeps every lane's path, (lanes, points, 6) doubles, 96 MB here. The API's largest run
#: (4 algorithms × 1000 trials × 500 points) fits.
MAX_LANE_POINTS = 2_000_000
#: The sampling radius of each sampling when none is given (rad): the best of the radii
#: measured (docs/results.md, "Beyond the paper").
SAMPLING_RADIUS = {Sampling.RANDOM: 0.05, Sampling.NULLSPACE: 0.02, Sampling.RING: 0.02}
#: The fields that say how candidates are drawn: a run gives a named design or a sampling
#: and radius, so defaults of one kind give way to the other as a whole.
DESIGN_FIELDS = ("design", "sampling", "radius")
#: Table I's run, the default of an experiment's: every algorithm, 100 trials and the
#: paper's design (12 random candidates, ρ = 0.05, greedy); fields an experiment's run
#: leaves out take these.
TABLE1_RUN: dict[str, Any] = {
    "algorithms": [v.value for v in Variant],
    "trials": 100,
    "design": DesignName.PAPER.value,
}


def over_defaults(defaults: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
    """``given`` over ``defaults``, where a design given in either form (a name, or a
    sampling and radius) replaces the defaults' design as a whole, and one given as null
    (the default's) leaves the defaults' in place."""
    if any(given.get(name) is not None for name in DESIGN_FIELDS):
        defaults = {k: v for k, v in defaults.items() if k not in DESIGN_FIELDS}
    else:
        given = {k: v for k, v in given.items() if k not in DESIGN_FIELDS}
    return {**defaults, **given}


class Reference(StrEnum):
    """What the planner tracks over its horizon."""

    NOMINAL = "nominal"  # the known r̃, shifted by the observed offset (paper: A_N, B_N)
    PREDICTED = "predicted"  # the LSTM's forecast from the observed poses (paper: A_P, B_P)


class HumanSource(StrEnum):
    """Where the human's handle r comes from."""

    SIMULATED = "simulated"  # the paper's: r = r̃ + D·cumsum(ϖ), drawn from (seed, trial)
    TRACKED = "tracked"  # a person, measured by the robot side's handle tracker, live
    RECORDED = "recorded"  # a recorded handle path (`human_recording`), replayed


class Clock(StrEnum):
    """How the robot side advances."""

    LOCKSTEP = "lockstep"  # one period per command: experiments run as fast as they can
    REALTIME = "realtime"  # a 10 Hz wall clock: the real robot


#: A matrix entry: finite and bounded (weights beyond 1e9 only overflow the DARE).
Entry = Annotated[float, Field(allow_inf_nan=False, ge=-1e9, le=1e9)]


Row3 = Annotated[list[Entry], Field(min_length=3, max_length=3)]
Row6 = Annotated[list[Entry], Field(min_length=6, max_length=6)]
Row9 = Annotated[list[Entry], Field(min_length=N_INPUT, max_length=N_INPUT)]
Matrix3 = Annotated[list[Row3], Field(min_length=3, max_length=3)]
Matrix6 = Annotated[list[Row6], Field(min_length=6, max_length=6)]
Matrix9 = Annotated[list[Row9], Field(min_length=N_INPUT, max_length=N_INPUT)]
Scale = Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)]
Rate = Annotated[float, Field(gt=0, le=1e3, allow_inf_nan=False)]
Rates9 = Annotated[list[Rate], Field(min_length=N_INPUT, max_length=N_INPUT)]


class ActuatorName(StrEnum):
    """The actuator models that come with the project (numerics/actuators.py)."""

    IDEAL = "ideal"  # the paper's robot: every command at once and exactly
    FETCH = "fetch"  # the Fetch's wheels, caps, accelerations, latency and lag


class ActuatorSettings(BaseModel):
    """Actuators of one's own (``--actuators FILE.json``); fields left out are not modelled."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    wheel_speed: Rate | None = Field(
        None, description="Largest rim speed of a wheel (m/s; the Fetch: 1.053)."
    )
    track: Rate = Field(FETCH_ROBOT.track_m or 0.0, description="Distance between the wheels (m).")
    speed: Rates9 | None = Field(
        None,
        description="Speed caps of u = [v (m/s), η (rad/s), 7 joint rates (rad/s)], beside "
        "the model file's.",
    )
    acceleration: Rates9 | None = Field(
        None,
        description="Largest change per second of each entry of u (m/s², rad/s²).",
    )
    latency_steps: int = Field(
        0, ge=0, le=10, description="Control periods (0.1 s) between a command and its effect."
    )
    lag_s: float = Field(
        0.0,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="Time constant of the velocity's first-order lag behind the command (s).",
    )


class RunSpec(BaseModel):
    """One run: ``algorithms`` × ``trials`` closed-loop trials of one setting.

    Trial k of every algorithm meets the same human and the same candidate draws, both
    drawn from (seed, k), so differences between algorithms are paired.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    trajectory: TrajectoryName = Field(
        TrajectoryName.A,
        description="Reference trajectory, 500 poses 0.1 s apart from the robot's carry pose: "
        "the paper's A (a slalom, 0.6 m/s) or B (sharp turns, 0.25 m/s) as reconstructed, or "
        "'slalom' and 'meander', their shapes at 0.18 m/s (the first A and B, "
        "docs/results.md).",
    )
    path: list[Row6] | None = Field(
        None,
        max_length=MAX_PATH_POINTS,
        description="A path of one's own instead of `trajectory`: rows [x, y, z, roll, pitch, "
        f"yaw] (m, rad) one every τ = 0.1 s, 2 to {MAX_PATH_POINTS}, taken as offsets from "
        "its first row and started at the robot's carry pose; every step within "
        f"{MAX_STEP_M} m and {MAX_STEP_RAD} rad of the one before (`cotransport run "
        "--trajectory FILE.csv` reads one). null: the built-in trajectory.",
    )
    human: HumanSource = Field(
        HumanSource.SIMULATED,
        description="Where the human's handle comes from: 'simulated' (the paper's: r = r̃ "
        "+ D·cumsum(ϖ), drawn from q, the seed and the trial), 'tracked' (a person, measured "
        "live by the robot side's tracker: the Fetch bridge's --tracker-topic, the sim's "
        "--handle-key; one trial of one algorithm) or 'recorded' (`human_recording` replayed).",
    )
    human_recording: list[Row6] | None = Field(
        None,
        max_length=MAX_PATH_POINTS,
        description="The handle's recorded poses for human = 'recorded', rows [x, y, z, roll, "
        "pitch, yaw] one every τ = 0.1 s, taken as `path` is (offsets from the first row, "
        "started at the carry pose), each step within a person's 3 m/s and 2π rad/s; at "
        "least as many as the run's points (`cotransport run --human FILE` reads a CSV or "
        "the human channel of an MCAP recording).",
    )
    path_shown: bool = Field(
        False,
        description="With a tracked human: the person was shown the trajectory and walks it, "
        "so the nominal reference is allowed (the run's record says so); otherwise a tracked "
        "run must use the predicted reference: a person's future is not known.",
    )
    reference: Reference = Field(
        Reference.NOMINAL,
        description="What the planner tracks: 'nominal' (the known r̃ shifted by the observed "
        "offset; the paper's A_N, B_N) or 'predicted' (the LSTM's forecast; A_P, B_P).",
    )
    algorithms: list[Variant] = Field(
        default_factory=lambda: [Variant.PO_HU, Variant.NPO_HU],
        min_length=1,
        max_length=len(Variant),
        description="Algorithms to compare (the paper's Table I), each run for every trial; "
        "no repeats.",
    )
    trials: int = Field(1, ge=1, le=1000, description="Trials per algorithm (paper: 100).")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="Seed of every random draw.")
    Q: Scale | Matrix6 = Field(
        1000.0,
        description="Tracking weight (dimensionless): a scale c for Q = c·I₆ (paper: 1000 or "
        "500), or the full symmetric positive semi-definite 6×6 Q over the pose error "
        "[x, y, z (m), roll, pitch, yaw (rad)].",
    )
    R: Annotated[float, Field(gt=0, le=1e9, allow_inf_nan=False)] | Matrix9 = Field(
        1.0,
        description="Input weight (dimensionless): a scale c for R = c·I₉ (paper: 1), or the "
        "full symmetric positive definite 9×9 R over u = [v (m/s), η, 7 joint rates (rad/s)].",
    )
    q: float = Field(
        0.4,
        title="q",  # not "Q", the tracking weight's title
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="Disturbance strength q (dimensionless, paper: 0.4 or 0.7): "
        "Σ = q·diag(0.015, 0.025, 0.015), read as `sigma` says. The simulated human is "
        "always drawn from q.",
    )
    sigma: SigmaConvention = Field(
        SigmaConvention.STD,
        description="How q·diag(0.015, 0.025, 0.015) is read: 'std' (standard deviations in "
        "m, Σ in m²; ours, docs/results.md) or 'literal' (the entries are the covariance in "
        "m², as printed in the paper).",
    )
    Sigma: Matrix3 | None = Field(
        None,
        description="The symmetric positive semi-definite 3×3 covariance of ϖ (m² per step) "
        "the planner scores with, instead of the one q gives; null: the one q gives. The "
        "simulated human is still drawn from q.",
    )
    kappa: float = Field(
        1.0,
        ge=0,
        le=1e9,
        allow_inf_nan=False,
        description="Weight κ of the pose change ‖θ̄ − θ₀‖² (per rad², paper: 1).",
    )
    horizon: int | None = Field(
        None,
        ge=1,
        le=100,
        description="MPC horizon H (control steps of 0.1 s); null: the paper's, 3 with the "
        f"predicted reference and 8 with the nominal one. At most {PREDICTED_MAX_HORIZON} "
        "with the predicted reference (the LSTM's reach).",
    )
    candidates: int = Field(
        12, ge=1, le=1024, description="Candidate poses |Θ| per step, θ₀ included (paper: 12)."
    )
    design: DesignName | None = Field(
        None,
        description="Candidate design: how Θ is drawn around θ₀ and its best pose chosen "
        "(numerics/candidates.py; docs/results.md, 'Candidate designs'): "
        + "; ".join(f"'{name.value}': {DESIGN_DOCS[name]}" for name in DesignName)
        + f". null: `sampling` and `radius` where given, else '{DEFAULT_DESIGN.value}' "
        "(ours, the default beyond Table I). Table I and an experiment's run take 'paper' "
        "unless told otherwise.",
    )
    sampling: Sampling | None = Field(
        None,
        description="Instead of a named design, one sampling at one radius, greedy: "
        "'nullspace' (the draws turned into the null space of J(θ₀), so a candidate keeps the "
        "EE where it is), 'random' (the paper's: each coordinate of θ₀ ± U(−ρ, ρ)) or 'ring' "
        "(evenly spaced on the circle of radius ρ in that null space). null: `design`'s "
        "(with `radius` alone: 'nullspace').",
    )
    radius: float | None = Field(
        None,
        ge=0,
        le=1.0,
        allow_inf_nan=False,
        description="Sampling radius ρ (rad) of `sampling`: the largest change of one "
        "coordinate of θ. "
        f"null: {SAMPLING_RADIUS[Sampling.NULLSPACE]} with 'nullspace' and 'ring', "
        f"{SAMPLING_RADIUS[Sampling.RANDOM]} with 'random'.",
    )
    period: int = Field(
        5, ge=1, le=1000, description="pPO-HU optimizes the pose every `period` steps (paper: 5)."
    )
    score_error: ScoreError = Field(
        ScoreError.CANDIDATE,
        description="Which e₀ scores a candidate: 'candidate' (ours: its own EE pose f(θ̄) − "
        "r(0)) or 'current' (the paper's: s₀ − r(0) for every candidate).",
    )
    n_points: int | None = Field(
        None,
        ge=2,
        le=MAX_PATH_POINTS,
        description=f"Run only the first n_points poses of the trajectory (2 to {N_POINTS}, "
        f"or to the length of `path`); null: all of them.",
    )
    backend: BackendName = Field(
        BackendName.KINEMATIC,
        description="What executes the commands in simulation: 'kinematic' (the exact "
        "whole-body kinematics) or 'mujoco' (MuJoCo physics).",
    )
    clock: Clock = Field(
        Clock.LOCKSTEP,
        description="'lockstep': the robot advances when a step's command arrives (as fast "
        "as the planner); 'realtime': a 10 Hz wall clock (the real robot).",
    )
    actuators: ActuatorName | ActuatorSettings = Field(
        ActuatorName.IDEAL,
        description="What stands between a command and the motion: 'ideal' (the paper's: "
        "at once and exactly), 'fetch' (the Fetch's wheel speeds, base and arm "
        "accelerations, one period of latency, a 50 ms lag), or settings of one's own "
        "(`--actuators FILE.json`). Both backends apply them; the planner keeps its commands "
        "within them.",
    )
    compensation: bool = Field(
        True,
        description="With actuators other than ideal: plan from the state predicted for the "
        "time a command takes effect (after the latency), lead the lag, and where "
        "accelerations are limited pay the input's rate in the command's MPC; false: the "
        "planner only keeps its commands feasible.",
    )

    @field_validator("algorithms", mode="before")
    @classmethod
    def _known_algorithms(cls, value: Any) -> Any:
        if isinstance(value, list | tuple):  # the core's parser: one message everywhere
            return [Variant.parse(v) if isinstance(v, str) else v for v in value]
        return value

    @field_validator("algorithms")
    @classmethod
    def _no_repeats(cls, value: list[Variant]) -> list[Variant]:
        if len(set(value)) != len(value):
            raise ValueError("an algorithm is listed twice")
        return value

    @field_validator("Q")
    @classmethod
    def _q_matrix(cls, value: float | list[list[float]]) -> float | list[list[float]]:
        return _checked_matrix(value, "Q", NX, definite=False)

    @field_validator("R")
    @classmethod
    def _r_matrix(cls, value: float | list[list[float]]) -> float | list[list[float]]:
        return _checked_matrix(value, "R", NU, definite=True)

    @field_validator("Sigma")
    @classmethod
    def _sigma_matrix(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        return None if value is None else _checked_matrix(value, "Sigma", 3, definite=False)

    @field_validator("path", "human_recording")
    @classmethod
    def _followable_path(
        cls, value: list[list[float]] | None, info: ValidationInfo
    ) -> list[list[float]] | None:
        if value is None:
            return None
        try:
            check_path(value) if info.field_name == "path" else check_recording(value)
        except ParameterError as exc:
            raise ValueError(f"expected {exc.expected}, got {exc.got}") from None
        return value

    @field_validator("n_points")
    @classmethod
    def _points_in_the_path(cls, value: int | None, info: ValidationInfo) -> int | None:
        path = info.data.get("path")
        available = len(path) if path is not None else N_POINTS
        if value is not None and value > available:
            raise ValueError(
                f"Input should be less than or equal to {available} (the trajectory's poses)"
            )
        return value

    @field_validator("horizon")
    @classmethod
    def _predicted_reach(cls, value: int | None, info: ValidationInfo) -> int | None:
        predicted = info.data.get("reference") is Reference.PREDICTED
        if predicted and value is not None and value > PREDICTED_MAX_HORIZON:
            raise ValueError(
                f"at most {PREDICTED_MAX_HORIZON} with reference = 'predicted' (the "
                f"predictor's reach), got {value}"
            )
        return value

    @model_validator(mode="after")
    def _one_design(self) -> Self:
        if self.design is not None and (self.sampling is not None or self.radius is not None):
            raise ValueError(
                "design: a named design, or a sampling and radius, not both (got design "
                f"{self.design.value!r} with sampling {self.sampling} and radius {self.radius})"
            )
        return self

    @model_validator(mode="after")
    def _human_source(self) -> Self:
        recorded = self.human is HumanSource.RECORDED
        if recorded != (self.human_recording is not None):
            raise ValueError("human_recording: given exactly when human = 'recorded'")
        if recorded and len(self.human_recording or []) < self.points():
            raise ValueError(
                f"human_recording: {len(self.human_recording or [])} poses, the run has "
                f"{self.points()}: give n_points or a longer recording"
            )
        tracked = self.human is HumanSource.TRACKED
        if self.path_shown and not tracked:
            raise ValueError("path_shown: applies to a tracked human (human = 'tracked')")
        if tracked and (self.trials != 1 or len(self.algorithms) != 1):
            raise ValueError(
                "human: a tracked human walks one trial of one algorithm: trials = 1 and one "
                f"algorithm, not {self.trials} × {len(self.algorithms)}"
            )
        if tracked and self.reference is Reference.NOMINAL and not self.path_shown:
            raise ValueError(
                "human: a tracked person's future is not known: use reference = 'predicted' (the "
                "LSTM's forecast), or set path_shown if the person was shown the trajectory "
                "and walks it"
            )
        return self

    # ------------------------------------------------------------------ derived quantities

    @property
    def horizon_steps(self) -> int:
        """H: the given horizon, or the paper's for the reference."""
        return self.horizon if self.horizon is not None else PAPER_HORIZON[self.reference]

    def points(self) -> int:
        """T, the number of trajectory points a trial runs."""
        if self.n_points is not None:
            return self.n_points
        return len(self.path) if self.path is not None else N_POINTS

    def candidate_design(self) -> CandidateDesign:
        """How the run's candidates are drawn and chosen: the named design, or the sampling
        at the radius (each defaulted), or the default design."""
        if self.sampling is None and self.radius is None:
            return DESIGNS[self.design or DEFAULT_DESIGN]
        sampling = self.sampling or Sampling.NULLSPACE
        radius = self.radius if self.radius is not None else SAMPLING_RADIUS[sampling]
        return CandidateDesign.single(sampling, radius)

    @property
    def design_name(self) -> str:
        """The design as the reports name it: its name, or ``sampling ρ = radius``."""
        if self.sampling is None and self.radius is None:
            return (self.design or DEFAULT_DESIGN).value
        (part,) = self.candidate_design().parts
        return f"{part.sampling.value} ρ = {part.radius_rad:g}"

    @property
    def reference_steps(self) -> int:
        """Steps of nominal reference a step reads: H, and one more per further step of a
        look-ahead's sequences."""
        return self.horizon_steps + self.candidate_design().lookahead - 1

    @property
    def trajectory_name(self) -> str:
        """The trajectory's name: A, B, or "custom" for a path of one's own."""
        return "custom" if self.path is not None else self.trajectory.value

    def digest(self) -> str:
        """SHA-256 of the canonical JSON: services echo it, so a planner knows that they act
        on exactly its specification."""
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()

    def lanes_refusal(self, lanes: int) -> str | None:
        """Why ``lanes`` lanes of this run cannot be set up at once (None: they can)."""
        if lanes * self.points() <= MAX_LANE_POINTS:
            return None
        return (
            f"{lanes} lanes × {self.points()} points is more than one setup holds "
            f"(lanes × points at most {MAX_LANE_POINTS:,})"
        )

    def steps_total(self) -> int:
        """Control steps of the whole run: algorithms × trials × (T − 1)."""
        return len(self.algorithms) * self.trials * (self.points() - 1)

    def nominal(self, kinematics: RobotKinematics) -> FloatArray:
        """r̃ (T, 6): the trajectory from the EE pose of the carry posture, base at the origin."""
        start = kinematics.ee_pose(np.zeros(2), kinematics.carry_posture)
        if self.path is not None:
            return custom(start, check_path(self.path)).poses[: self.points()]
        return trajectory(self.trajectory, start).poses[: self.points()]

    def horizon_source(self, kinematics: RobotKinematics, lstm_weights: str = "") -> HorizonSource:
        """Where the run's r̃ horizons come from: the nominal path shifted by the observed
        offset, or the LSTM (loaded only when asked for; ``lstm_weights``: its file, else
        the shipped one)."""
        if self.reference is Reference.PREDICTED:
            from cotransport.numerics.prediction import DEFAULT_WEIGHTS, LstmPredictor

            weights = Path(lstm_weights) if lstm_weights else DEFAULT_WEIGHTS
            return LstmPredictor(horizon=self.horizon_steps, weights=weights)
        return NominalHorizon(self.nominal(kinematics), self.reference_steps)

    def human_path(self, trial: int, kinematics: RobotKinematics) -> FloatArray:
        """r (T, 6): the handle the human of trial ``trial`` leads along, simulated or
        recorded (a tracked human's is measured as the run goes).

        Raises:
            ParameterError: the human is tracked.
        """
        if self.human is HumanSource.TRACKED:
            raise ParameterError("human", "a simulated or recorded human here", "tracked")
        if self.human_recording is not None:
            start = kinematics.ee_pose(np.zeros(2), kinematics.carry_posture)
            return custom(start, check_recording(self.human_recording)).poses[: self.points()]
        return human_path(self.nominal(kinematics), self.human_sigma(), self.seed, trial)

    def human_sigma(self) -> FloatArray:
        """Σ of the simulated human's disturbance (m² per step), from q."""
        return sigma_from_q(self.q, self.sigma)

    def weights(self) -> CostWeights:
        """Q, R, Σ and κ the planner scores with (PO-NHU then sets Σ = 0)."""
        Sigma = np.asarray(self.Sigma) if self.Sigma is not None else self.human_sigma()
        return CostWeights(
            Q=_as_matrix(self.Q, NX), R=_as_matrix(self.R, NU), Sigma=Sigma, kappa=self.kappa
        )

    def actuator_model(self) -> Actuators:
        """The run's actuators (numerics/actuators.py)."""
        if isinstance(self.actuators, ActuatorSettings):
            settings = self.actuators.model_dump()
            for name in ("speed", "acceleration"):
                if settings[name] is not None:
                    settings[name] = tuple(settings[name])
            return Actuators(name="custom", **settings)
        return PRESETS[self.actuators.value]

    def planner_config(self, variant: Variant, weights: CostWeights | None = None) -> PlannerConfig:
        """Algorithm 1's configuration for one of the run's algorithms."""
        return PlannerConfig(
            weights=weights if weights is not None else self.weights(),
            variant=variant,
            horizon=self.horizon_steps,
            n_candidates=self.candidates,
            design=self.candidate_design(),
            period=self.period,
            score_error=self.score_error,
        )


def _as_matrix(value: float | list[list[float]], n: int) -> FloatArray:
    return np.asarray(value, dtype=np.float64) if isinstance(value, list) else value * np.eye(n)


def _checked_matrix(value: Any, name: str, n: int, definite: bool) -> Any:
    if not isinstance(value, list):
        return value
    try:
        symmetric_matrix(np.asarray(value, dtype=np.float64), name, n, definite=definite)
    except ParameterError as exc:
        raise ValueError(f"expected {exc.expected}, got {exc.got}") from None
    return value


#: Cells of an experiment's grid at most (Table I has 16): each is validated as a run when
#: the experiment is, so the grid is bounded before any of them is made.
MAX_GRID_CELLS = 256
#: Validation context (``{VALIDATED: True}``) of an experiment read back from where it was
#: kept after it was validated: its grid is not checked, nor its cells made, again (one
#: kept by an earlier release still reads).
VALIDATED = "validated"


class Grid(BaseModel):
    """The values an experiment sweeps; a field left null is not swept (the run's value holds).

    The defaults are the paper's Table I: trajectories A and B, the predicted and the nominal
    reference, Q = 1000·I₆ and 500·I₆, q = 0.4 and 0.7. Each value is listed once (a cell
    is run once), and the product of the lists' lengths is at most :data:`MAX_GRID_CELLS`.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    trajectory: list[TrajectoryName] | None = Field(
        default_factory=lambda: list(PAPER_TRAJECTORIES),
        min_length=1,
        description="Trajectories (default: the paper's A and B).",
    )
    reference: list[Reference] | None = Field(
        default_factory=lambda: [Reference.PREDICTED, Reference.NOMINAL],
        min_length=1,
        description="References (predicted first, as the paper's rows).",
    )
    Q: list[Scale] | None = Field(
        default_factory=lambda: [1000.0, 500.0],
        min_length=1,
        description=f"Scales c of Q = c·I₆ (at most {MAX_GRID_CELLS} cells in all).",
    )
    q: list[Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)]] | None = Field(
        default_factory=lambda: [0.4, 0.7],
        min_length=1,
        title="q",
        description=f"Disturbance strengths q (at most {MAX_GRID_CELLS} cells in all).",
    )

    @field_validator("trajectory", "reference", "Q", "q")
    @classmethod
    def _each_once(cls, value: list[Any] | None, info: ValidationInfo) -> list[Any] | None:
        checked = (info.context or {}).get(VALIDATED)
        if not checked and value is not None and len(set(value)) != len(value):
            raise ValueError("a value is listed twice: each cell is run once")
        return value

    @model_validator(mode="after")
    def _bounded(self, info: ValidationInfo) -> Self:
        checked = (info.context or {}).get(VALIDATED)
        if not checked and self.cell_count() > MAX_GRID_CELLS:
            sizes = " × ".join(f"{len(values)} {name}" for name, values in self.axes().items())
            raise ValueError(
                f"{self.cell_count()} cells ({sizes}): at most {MAX_GRID_CELLS}; sweep fewer values"
            )
        return self

    def axes(self) -> dict[str, list[Any]]:
        """The swept fields and their values, in the grid's order."""
        return {name: values for name, values in self if values is not None}

    def cell_count(self) -> int:
        """How many cells the grid has, counted without making them."""
        return math.prod(len(values) for values in self.axes().values())


class Cell(BaseModel):
    """One grid point of an experiment: a row of Table I, run for every algorithm."""

    model_config = ConfigDict(frozen=True)

    spec: RunSpec

    @property
    def name(self) -> str:
        """``A_P``, ``B_N``...: the trajectory and the reference, as the paper names rows."""
        reference = "P" if self.spec.reference is Reference.PREDICTED else "N"
        return f"{self.spec.trajectory_name}_{reference}"

    @property
    def paper_name(self) -> str:
        """The row of the paper's Table I this cell stands in for (``A_N`` for ``slalom_N``,
        see trajectories.PAPER_ROLE); a path of one's own has none and keeps its name."""
        trajectory = self.spec.trajectory_name
        return self.name.replace(trajectory, PAPER_ROLE.get(trajectory, trajectory), 1)

    @property
    def key(self) -> str:
        """``A_P_Q1000_q0.4``: the cell's name and weights, exactly (cells of a grid have
        distinct keys: they name its unit files)."""
        Q = f"Q{_exact(self.spec.Q)}" if isinstance(self.spec.Q, float) else "Qmatrix"
        return f"{self.name}_{Q}_q{_exact(self.spec.q)}"


def _exact(value: float) -> str:
    """The shortest text that reads back as ``value`` exactly: ``1000`` for 1000.0, and
    ``0.4000001`` where ``:g`` would round it to ``0.4``."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


class Experiment(BaseModel):
    """A grid of runs: every combination of ``grid``'s values, applied to ``run``.

    The default is the paper's Table I: its 16 cells × 4 algorithms × 100 trials.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    run: RunSpec = Field(
        default_factory=lambda: RunSpec(**TABLE1_RUN),
        description="Every setting the grid does not sweep (algorithms, trials, seed...); "
        "a field left out is Table I's: all four algorithms, 100 trials, the paper's "
        "'random' sampling.",
    )
    grid: Grid = Field(default_factory=Grid, description="The values swept.")

    @field_validator("run", mode="before")
    @classmethod
    def _table1_defaults(cls, value: Any) -> Any:
        return over_defaults(TABLE1_RUN, value) if isinstance(value, dict) else value

    @model_validator(mode="after")
    def _cells_valid(self, info: ValidationInfo) -> Self:
        if self.run.path is not None and self.grid.trajectory is not None:
            raise ValueError(
                "run.path replaces the trajectory: set grid.trajectory to null to sweep it"
            )
        if not (info.context or {}).get(VALIDATED):
            self.cells()  # every combination must be a valid run (a predicted horizon, say)
        return self

    def cell_count(self) -> int:
        """How many cells the experiment has, counted without making them."""
        return self.grid.cell_count()

    def cells(self) -> list[Cell]:
        """The grid's runs, trajectory first, then reference, Q and q (Table I's order)."""
        axes = self.grid.axes()
        base = self.run.model_dump()
        return [
            Cell(spec=RunSpec.model_validate({**base, **dict(zip(axes, combo, strict=True))}))
            for combo in itertools.product(*axes.values())
        ]
