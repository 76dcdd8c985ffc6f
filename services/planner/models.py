"""The HTTP API's schemas: what a client sends (``*Create``) and what it gets (``*Public``).

Every field says its unit and limits; the OpenAPI document is generated from these.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cotransport.numerics.planning import Variant
from cotransport.spec import Clock, Experiment, Grid, RunSpec


class JobKind(StrEnum):
    RUN = "run"
    EXPERIMENT = "experiment"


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


class ExperimentArtifact(StrEnum):
    """What an experiment leaves, as ``cotransport table1`` writes it."""

    TABLE_CSV = "table1.csv"
    TABLE_MD = "table1.md"
    PATHS = "fig3_paths.png"
    COST = "fig4_accumulated_cost.png"


MEDIA_TYPES = {
    ArtifactName.RESULTS: "text/csv",
    ArtifactName.TRIALS: "text/csv",
    ArtifactName.STEPS: "text/csv",
    ArtifactName.PATHS: "image/png",
    ArtifactName.COST: "image/png",
    ArtifactName.RECORDING: "application/octet-stream",
    ExperimentArtifact.TABLE_CSV: "text/csv",
    ExperimentArtifact.TABLE_MD: "text/markdown",
    ExperimentArtifact.PATHS: "image/png",
    ExperimentArtifact.COST: "image/png",
}


class RunCreate(RunSpec):
    """A run (one algorithm, one trial) or an experiment (several algorithms × trials), and
    where it runs.

    Trials run one after the other through the stack, algorithm by algorithm; trial k of
    every algorithm sees the same human disturbance and candidate draws (seed, k).
    """

    model_config = ConfigDict(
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

    target: Target = Field(
        Target.SIM,
        description="'sim' (the simulator) or 'fetch' (the real robot through the Fetch "
        "bridge, which serves the same keys); 'fetch' needs confirm_real_robot = true.",
    )
    confirm_real_robot: StrictBool = Field(
        False,
        validate_default=True,
        description="Must be true for target = fetch: the robot will move. JSON true only "
        '(not "true" or 1: a robot moves on an explicit yes).',
    )
    recording: bool = Field(
        False, description="Record every key of the run to an MCAP file (an artifact)."
    )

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

    @model_validator(mode="after")
    def _one_setup(self) -> Self:
        # the simulator runs every lane of a run in one batch: one setup
        refusal = self.lanes_refusal(len(self.algorithms) * self.trials)
        if self.target is Target.SIM and refusal is not None:
            raise ValueError(f"{refusal}: run fewer trials, or an experiment (it batches them)")
        return self

    def spec(self) -> RunSpec:
        """The run specification alone (without where it runs)."""
        return RunSpec.model_validate(self.model_dump(include=set(RunSpec.model_fields)))


class ExperimentCreate(Experiment):
    """A grid of runs through the services: ``grid`` ("table1", or the values to sweep) over
    ``run`` (every other setting). The default is the paper's Table I: 16 cells × 4
    algorithms × 100 trials. Its table and figures are those of ``cotransport table1``, with
    the same numbers for the same seed."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"grid": "table1", "run": {"trials": 100, "seed": 0}},
                {
                    "grid": {
                        "trajectory": ["A"],
                        "reference": ["nominal"],
                        "Q": [1000],
                        "q": [0.4],
                    },
                    "run": {"algorithms": ["PO-HU", "NPO-HU"], "trials": 20},
                },
            ]
        },
    )

    grid: Grid = Field(
        default_factory=Grid,
        description="The values swept: 'table1' (Table I's trajectories A, B × references "
        "predicted, nominal × Q = 1000, 500 × q = 0.4, 0.7) or lists of trajectory, "
        "reference, Q (scales) and q; a field left out is not swept.",
    )

    @field_validator("grid", mode="before")
    @classmethod
    def _named(cls, value: Any) -> Any:
        if value == "table1":
            return Grid()
        if isinstance(value, str):
            raise ValueError(f"expected 'table1' or the values to sweep, got {value!r}")
        return value

    def steps_total(self) -> int:
        return self.cell_count() * self.run.steps_total()


class Progress(BaseModel):
    steps_done: int = Field(ge=0, description="Control steps completed, all trials together.")
    steps_total: int = Field(ge=0, description="Control steps of the whole run.")
    trials_done: int = Field(ge=0, description="Trials completed (all algorithms).")
    trials_total: int = Field(ge=0, description="algorithms × trials.")
    algorithm: Variant | None = Field(None, description="The algorithm running now.")
    trial: int | None = Field(None, ge=0, description="The trial running now.")


class TrialPublic(BaseModel):
    algorithm: Variant = Field(description="The algorithm of the trial.")
    trial: int = Field(ge=0, description="Trial index k (its draws come from (seed, k)).")
    cost_total: float = Field(
        description="C_total of the trial in the paper's accounting: tracking + input + pose "
        "(dimensionless)."
    )
    cost_total_executed: float | None = Field(
        description="C_total charging the executed commands instead of the MPC's inputs: "
        "tracking + input_executed + pose (null for trials stored before it was recorded)."
    )
    tracking: float = Field(description="Σ ‖e(t+1)‖²_Q, the tracking part of C_total.")
    input: float = Field(
        description="Σ ‖u*(0)‖²_R, the MPC's inputs: the input part of the paper's C_total."
    )
    input_executed: float | None = Field(
        description="Σ ‖u(t)‖²_R of the executed commands (the MPC's input plus the pose "
        "change (θ̄ − θ)/τ, as clipped to the limits)."
    )
    pose: float = Field(description="Σ κ‖θ̄ − θ‖², the pose-change part of C_total.")
    steps: int = Field(ge=0, description="Control steps of the trial (T − 1).")
    deadline_misses: int = Field(
        ge=0,
        description="Steps whose planning took longer than τ = 0.1 s, or (realtime) whose "
        "period the robot ran with u = 0 because its command came too late.",
    )
    ee_error_max: float | None = Field(
        None,
        description="The largest EE position error max_t ‖s(t) − r(t)‖ of the trial (m): how "
        "far the person at the other end was pulled or pushed at worst; above 0.2 m the "
        "trial is a failure (null for trials stored before it was recorded).",
    )
    saturated_fraction: float | None = Field(
        None,
        description="The share of the trial's steps with an actuator at its speed cap or a "
        "joint at a position limit (null for trials stored before it was recorded).",
    )


class AlgorithmResult(BaseModel):
    algorithm: Variant = Field(description="The algorithm these statistics are of.")
    n: int = Field(ge=0, description="Finished trials.")
    mean: float | None = Field(description="Mean C_total over the trials.")
    std: float | None = Field(description="Sample standard deviation of C_total (n ≥ 2).")
    ci95: float | None = Field(
        description="Half-width of the 95 % confidence interval of the mean, 1.96·std/√n "
        "(as in Table I; n ≥ 2)."
    )
    median: float | None = Field(description="Median C_total (C_total has heavy tails).")
    p95: float | None = Field(description="95th percentile of C_total.")
    max: float | None = Field(description="The largest C_total.")
    over_10cm: float | None = Field(
        description="Share of the trials whose EE error ever exceeded 0.1 m (of those that "
        "recorded it)."
    )
    over_20cm: float | None = Field(
        description="Share of the trials whose EE error ever exceeded 0.2 m: the failures."
    )
    saturated_fraction: float | None = Field(
        description="Share of the steps, all trials together, with an actuator at its speed "
        "cap or a joint at a position limit."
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
    rejected: dict[str, dict[str, int]] = Field(
        default_factory=dict,
        description="Frames on the run's keys the planner refused, by kind and why (not "
        "signed, malformed, robot, lanes, other observation: schemas/run_event.json), all "
        "its batches together; empty while it runs, or if none was.",
    )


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
    served: int = Field(ge=0, description="Requests it answered.")
    fallbacks: int = Field(
        ge=0, description="Requests it did not answer in time or well (scored by the planner)."
    )
    faults: int = Field(
        ge=0, description="Costs of its that disagreed with the planner's own evaluation."
    )
    excluded: str | None = Field(
        description="Why it is no longer asked (a fault), or null while it is."
    )
    rate: float = Field(ge=0, description="Its measured rate (candidate-steps per second).")
    latency_ms: float = Field(ge=0, description="Its round trip beyond compute (ms).")


class WorkersPublic(BaseModel):
    workers: list[WorkerPublic] = Field(description="Live workers, by id.")
    count: int = Field(ge=0, description="How many are live.")
    deadline_ms: float = Field(gt=0, description="How long a step waits for the workers (ms).")
    impostor_replies: int = Field(
        ge=0,
        description="Replies ignored because they came from a Zenoh session other than the "
        "one that answered the worker's first request (another service answering its key).",
    )


class SimPublic(BaseModel):
    id: str = Field(description="The simulator's id (its liveliness token); it owns '<id>-…'.")
    batches: int = Field(ge=0, description="Experiment batches it finished.")
    lost: int = Field(
        ge=0, description="Batches it was running when it went away (run again elsewhere)."
    )
    in_flight: int = Field(ge=0, description="Batches it runs now.")
    rate: float = Field(
        ge=0,
        description="Trial-steps per second a batch of it ran at (0 before its first): its "
        "share of an experiment follows it.",
    )


class SimsPublic(BaseModel):
    sims: list[SimPublic] = Field(description="Live simulators, by id.")
    count: int = Field(ge=0, description="How many are live.")
    batches_in_flight: int = Field(ge=1, description="Batches each one runs at once.")


class Health(BaseModel):
    status: Literal["ok"] = Field(description="'ok' while the API serves.")
    queued: int = Field(ge=0, description="Runs waiting.")
    running: str | None = Field(description="The run executing now, if any.")


class ErrorPublic(BaseModel):
    detail: str = Field(description="What went wrong, in words.")


class Units(BaseModel):
    done: int = Field(ge=0, description="Unit files written (a unit: 25 trials of an algorithm).")
    total: int = Field(ge=0, description="Units of the whole experiment.")


class ExperimentPublic(BaseModel):
    id: str = Field(description="The experiment's id.")
    state: RunState = Field(
        description="queued → running → finished | failed | cancelled; an experiment the API "
        "stopped is queued again and resumes from its finished units."
    )
    created_at: datetime = Field(description="When it was submitted (UTC).")
    started_at: datetime | None = Field(description="When it first started (UTC).")
    finished_at: datetime | None = Field(description="When it ended (UTC).")
    config: ExperimentCreate = Field(description="The grid and run, as submitted.")
    progress: Progress = Field(description="Control steps and trials (lanes) done.")
    units: Units = Field(description="Unit files written: what a resume keeps.")
    table: list[dict[str, Any]] = Field(
        description="Table I's rows once finished: traj, Q, q, algorithm, design, "
        "accounting, C_total's mean, std, ci95, n, median, p95 and max, and the failures: "
        "over_10cm and over_20cm (shares of trials whose EE error exceeded 0.1 and 0.2 m), "
        "saturated_fraction (share of steps at a speed cap or a position limit)."
    )
    error: str | None = Field(description="Why it failed, for state 'failed'.")


class ExperimentsPublic(BaseModel):
    experiments: list[ExperimentPublic] = Field(description="Experiments, newest first.")
    count: int = Field(ge=0, description="Experiments in this page.")
