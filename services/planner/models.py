"""The HTTP API's schemas: what a client sends (``*Create``) and what it gets (``*Public``).

Every field says its unit and limits; the OpenAPI document is generated from these.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from cotransport.checks import symmetric_matrix
from cotransport.errors import ParameterError
from cotransport.numerics.trajectories import N_POINTS

#: A matrix entry: finite and bounded (weights beyond 1e9 only overflow the DARE).
Entry = Annotated[float, Field(allow_inf_nan=False, ge=-1e9, le=1e9)]
Matrix3 = Annotated[
    list[Annotated[list[Entry], Field(min_length=3, max_length=3)]],
    Field(min_length=3, max_length=3),
]
Matrix6 = Annotated[
    list[Annotated[list[Entry], Field(min_length=6, max_length=6)]],
    Field(min_length=6, max_length=6),
]
Matrix9 = Annotated[
    list[Annotated[list[Entry], Field(min_length=9, max_length=9)]],
    Field(min_length=9, max_length=9),
]


class Trajectory(StrEnum):
    A = "A"
    B = "B"


class Reference(StrEnum):
    NOMINAL = "nominal"
    PREDICTED = "predicted"


class Algorithm(StrEnum):
    PO_HU = "PO-HU"
    PPO_HU = "pPO-HU"
    NPO_HU = "NPO-HU"
    PO_NHU = "PO-NHU"


class SigmaConvention(StrEnum):
    STD = "std"
    LITERAL = "literal"


class Sampling(StrEnum):
    RANDOM = "random"
    NULLSPACE = "nullspace"


class Backend(StrEnum):
    KINEMATIC = "kinematic"
    MUJOCO = "mujoco"


class Clock(StrEnum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class Target(StrEnum):
    SIM = "sim"
    FETCH = "fetch"


class RunState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    FINISHED = "finished"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"

    @property
    def terminal(self) -> bool:
        return self not in (RunState.QUEUED, RunState.RUNNING)


class ArtifactName(StrEnum):
    RESULTS = "results.csv"
    TRIALS = "trials.csv"
    STEPS = "steps.csv"
    PATHS = "paths.png"
    COST = "cost.png"
    RECORDING = "recording.mcap"


MEDIA_TYPES = {
    ArtifactName.RESULTS: "text/csv",
    ArtifactName.TRIALS: "text/csv",
    ArtifactName.STEPS: "text/csv",
    ArtifactName.PATHS: "image/png",
    ArtifactName.COST: "image/png",
    ArtifactName.RECORDING: "application/octet-stream",
}


def _checked(value: list[list[float]] | None, name: str, n: int, definite: bool) -> Any:
    if value is None:
        return None
    try:
        symmetric_matrix(np.asarray(value, dtype=np.float64), name, n, definite=definite)
    except ParameterError as exc:
        raise ValueError(f"expected {exc.expected}, got {exc.got}") from None
    return value


class RunCreate(BaseModel):
    """A run (one algorithm, one trial) or an experiment (several algorithms × trials).

    Trials run one after the other through the stack, algorithm by algorithm; trial k of
    every algorithm sees the same human disturbance and candidate draws (seed, k).
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "trajectory": "A",
                    "algorithms": ["PO-HU", "NPO-HU"],
                    "q": 0.4,
                    "trials": 3,
                    "n_points": 80,
                }
            ]
        },
    )

    trajectory: Trajectory = Field(
        Trajectory.A, description="Reference trajectory: A (smooth slalom) or B (sharp turns)."
    )
    reference: Reference = Field(
        Reference.NOMINAL,
        description="What the planner tracks: the nominal r̃ shifted by the observed offset, "
        "or the predictor's (LSTM) forecast.",
    )
    algorithms: list[Algorithm] = Field(
        default_factory=lambda: [Algorithm.PO_HU, Algorithm.NPO_HU],
        min_length=1,
        max_length=4,
        description="Algorithms to compare (paper Table I), each run for every trial; no repeats.",
    )
    Q: Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)] | Matrix6 = Field(
        1000.0,
        description="Tracking weight: a scale c (Q = c·I₆, dimensionless, 0 to 1e9) or the "
        "full symmetric positive semi-definite 6×6 Q (rows of [x, y, z, roll, pitch, yaw]).",
    )
    R: Matrix9 | None = Field(
        None,
        description="Input weight: a symmetric positive definite 9×9 R over "
        "u = [v, η, 7 joint rates]; null means R = I₉.",
    )
    q: float = Field(
        0.4,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="Disturbance strength (dimensionless, 0 to 10): Σ = q·diag(0.015², 0.025², "
        "0.015²) m² per step (sigma = std). The simulated human is always drawn from q.",
    )
    Sigma: Matrix3 | None = Field(
        None,
        description="Full symmetric positive semi-definite 3×3 disturbance covariance "
        "(m² per step) the planner scores with instead of the one q gives; the simulated "
        "human's disturbance is still drawn from q and sigma.",
    )
    sigma: SigmaConvention = Field(
        SigmaConvention.STD,
        description="How q·diag(0.015, 0.025, 0.015) is read: 'std' (entries are standard "
        "deviations, m) or 'literal' (entries are variances, m²).",
    )
    horizon: int = Field(8, ge=1, le=100, description="MPC horizon H (control steps of 0.1 s).")
    candidates: int = Field(
        12, ge=1, le=1024, description="Candidate poses |Θ| per step, θ₀ included."
    )
    sampling: Sampling = Field(
        Sampling.RANDOM,
        description="Candidate sampling: 'random' (each coordinate of θ₀ ± U(−ρ, ρ)) or "
        "'nullspace' (the same draws projected on the null space of J(θ₀)).",
    )
    radius: float = Field(
        0.05,
        ge=0,
        le=1.0,
        allow_inf_nan=False,
        description="Sampling radius ρ (rad, 0 to 1): largest change of one coordinate of θ.",
    )
    trials: int = Field(1, ge=1, le=1000, description="Trials per algorithm (1 to 1000).")
    seed: int = Field(
        0, ge=0, le=2**63 - 1, description="Seed of every random draw (0 to 2⁶³ − 1)."
    )
    n_points: int | None = Field(
        None,
        ge=2,
        le=N_POINTS,
        description=f"Run only the first n_points poses of the trajectory (2 to {N_POINTS}, "
        f"0.1 s apart); null runs all {N_POINTS}.",
    )
    backend: Backend = Field(
        Backend.KINEMATIC,
        description="Simulated robot: exact kinematics or MuJoCo physics (target=sim only).",
    )
    clock: Clock = Field(
        Clock.LOCKSTEP,
        description="'lockstep': the robot advances when a step's command arrives (as fast "
        "as the planner); 'realtime': a 10 Hz wall clock. The real robot needs 'realtime'.",
    )
    target: Target = Field(
        Target.SIM,
        description="'sim' (the simulator) or 'fetch' (the real robot through the Fetch "
        "bridge, which serves the same keys); 'fetch' needs confirm_real_robot = true.",
    )
    confirm_real_robot: bool = Field(
        False,
        validate_default=True,
        description="Must be true for target = fetch: the robot will move.",
    )
    recording: bool = Field(
        False, description="Record every key of the run to an MCAP file (an artifact)."
    )

    @field_validator("algorithms")
    @classmethod
    def _no_repeats(cls, value: list[Algorithm]) -> list[Algorithm]:
        if len(set(value)) != len(value):
            raise ValueError("an algorithm is listed twice")
        return value

    @field_validator("Q")
    @classmethod
    def _q_matrix(cls, value: float | list[list[float]]) -> float | list[list[float]]:
        if isinstance(value, list):
            return _checked(value, "Q", 6, definite=False)
        return value

    @field_validator("R")
    @classmethod
    def _r_matrix(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        return _checked(value, "R", 9, definite=True)

    @field_validator("Sigma")
    @classmethod
    def _sigma_matrix(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        return _checked(value, "Sigma", 3, definite=False)

    @field_validator("target")
    @classmethod
    def _real_robot_clock(cls, value: Target, info: ValidationInfo) -> Target:
        if value is Target.FETCH and info.data.get("clock") is not Clock.REALTIME:
            raise ValueError("the real robot runs on the wall clock: set clock = 'realtime'")
        return value

    @field_validator("confirm_real_robot")
    @classmethod
    def _confirmed(cls, value: bool, info: ValidationInfo) -> bool:
        if info.data.get("target") is Target.FETCH and not value:
            raise ValueError("target = 'fetch' moves the real robot: set confirm_real_robot = true")
        return value

    def points(self) -> int:
        """T, the number of trajectory points a trial runs."""
        return min(self.n_points, N_POINTS) if self.n_points is not None else N_POINTS

    def steps_total(self) -> int:
        return len(self.algorithms) * self.trials * (self.points() - 1)


class Progress(BaseModel):
    steps_done: int = Field(ge=0, description="Control steps completed, all trials together.")
    steps_total: int = Field(ge=0, description="Control steps of the whole run.")
    trials_done: int = Field(ge=0, description="Trials completed (all algorithms).")
    trials_total: int = Field(ge=0, description="algorithms × trials.")
    algorithm: Algorithm | None = Field(None, description="The algorithm running now.")
    trial: int | None = Field(None, ge=0, description="The trial running now.")


class TrialPublic(BaseModel):
    algorithm: Algorithm = Field(description="The algorithm of the trial.")
    trial: int = Field(ge=0, description="Trial index k (its draws come from (seed, k)).")
    cost_total: float = Field(description="C_total of the trial (dimensionless).")
    tracking: float = Field(description="Σ ‖e(t+1)‖²_Q, the tracking part of C_total.")
    input: float = Field(description="Σ ‖u(t)‖²_R, the input part of C_total.")
    pose: float = Field(description="Σ κ‖θ̄ − θ‖², the pose-change part of C_total.")
    steps: int = Field(ge=0, description="Control steps of the trial (T − 1).")
    deadline_misses: int = Field(
        ge=0, description="Steps whose planning took longer than τ = 0.1 s."
    )


class AlgorithmResult(BaseModel):
    algorithm: Algorithm = Field(description="The algorithm these statistics are of.")
    n: int = Field(ge=0, description="Finished trials.")
    mean: float | None = Field(description="Mean C_total over the trials.")
    std: float | None = Field(description="Sample standard deviation of C_total (n ≥ 2).")
    ci95: float | None = Field(
        description="Half-width of the 95 % confidence interval of the mean, 1.96·std/√n "
        "(as in Table I; n ≥ 2)."
    )
    cost_total: list[float] = Field(description="C_total of every finished trial, by trial.")
    deadline_misses: int = Field(ge=0, description="Steps over τ, all trials together.")


class RunPublic(BaseModel):
    id: str = Field(description="The run's id.")
    state: RunState = Field(
        description="queued → running → finished | failed | cancelled; 'interrupted' if the "
        "API stopped while it ran."
    )
    created_at: datetime = Field(description="When the run was submitted (UTC).")
    started_at: datetime | None = Field(description="When its first trial started (UTC).")
    finished_at: datetime | None = Field(description="When it ended (UTC).")
    config: RunCreate = Field(description="The configuration as submitted (defaults filled).")
    robot: str = Field(description="The robot namespace it runs on.")
    progress: Progress = Field(description="How far it is.")
    results: list[AlgorithmResult] = Field(description="Per algorithm, over finished trials.")
    trials: list[TrialPublic] = Field(description="Every finished trial.")
    error: str | None = Field(description="Why it failed, for state 'failed'.")


class RunsPublic(BaseModel):
    runs: list[RunPublic] = Field(description="Runs, newest first.")
    count: int = Field(ge=0, description="Runs in this page.")


class ArtifactPublic(BaseModel):
    name: ArtifactName = Field(description="File name (the last part of its url).")
    media_type: str = Field(description="Its content type.")
    size_bytes: int = Field(ge=0, description="Its size (bytes).")
    url: str = Field(description="Path to download it from.")


class ArtifactsPublic(BaseModel):
    artifacts: list[ArtifactPublic] = Field(
        description="What the run has now: results.csv and trials.csv always; steps.csv, "
        "paths.png and cost.png once it has ended with a trial; recording.mcap once a "
        "recorded run has ended."
    )


class WorkerPublic(BaseModel):
    id: str = Field(description="The worker's id (its liveliness token).")
    fallbacks: int = Field(
        ge=0, description="Candidate parts it did not answer in time (scored by the planner)."
    )


class WorkersPublic(BaseModel):
    workers: list[WorkerPublic] = Field(description="Live workers, by id.")
    count: int = Field(ge=0, description="How many are live.")
    deadline_ms: float = Field(gt=0, description="How long a step waits for the workers (ms).")


class Health(BaseModel):
    status: Literal["ok"] = Field(description="'ok' while the API serves.")
    queued: int = Field(ge=0, description="Runs waiting.")
    running: str | None = Field(description="The run executing now, if any.")


class ErrorPublic(BaseModel):
    detail: str = Field(description="What went wrong, in words.")
