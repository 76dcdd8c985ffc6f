"""What a run leaves behind: its results table, per-step traces and figures.

``results.csv`` and ``trials.csv`` are made from the database on request (they are always
there and always agree with ``GET /runs/{id}``); ``steps.csv``, ``paths.png`` and
``cost.png`` are written when the run ends, from its batches' results: the states and human
poses the robot side published, and the transition costs the planner summed, so the last
accumulated cost of a trial is its C_total.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.apps.stats import outcome_summary
from cotransport.extras import requires_extra
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime.remote import Lane

from .models import AlgorithmResult, ArtifactName, RunCreate, TrialPublic

with requires_extra("plots", "figures"):
    import matplotlib

    matplotlib.use("Agg")  # files only, no display

    import matplotlib.pyplot as plt

POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
#: Trials per unit file of an experiment: the in-process sweep's default chunk, so the two
#: write the same files.
EXPERIMENT_CHUNK = 25
TRIAL_COLUMNS = tuple(TrialPublic.model_fields)
#: A run's results beyond the mean: C_total's tails, and the failures.
FAILURE_FIELDS = ("median", "p95", "max", "over_10cm", "over_20cm", "saturated_fraction")


def algorithm_results(config: RunCreate, trials: Sequence[TrialPublic]) -> list[AlgorithmResult]:
    """Mean, sample std and 95 % half-width (1.96·std/√n, as Table I) of C_total, its
    median, p95 and max, and the failures (apps.stats): the shares of trials whose EE error
    exceeded 10 and 20 cm and of steps at a speed cap or a position limit, over the trials
    that recorded them."""
    out = []
    for algorithm in config.algorithms:
        rows = sorted((t for t in trials if t.algorithm == algorithm.value), key=lambda t: t.trial)
        cost = np.array([t.cost_total for t in rows])
        n = len(cost)
        tails: dict[str, float | None] = dict.fromkeys(FAILURE_FIELDS)
        if n:
            summary = outcome_summary(cost)._asdict()
            tails.update({k: summary[k] for k in ("median", "p95", "max")})
        recorded = [t for t in rows if t.ee_error_max is not None]
        if recorded:
            failures = outcome_summary(
                np.array([t.cost_total for t in recorded]),
                np.array([t.ee_error_max for t in recorded]),
                np.array([t.saturated_fraction for t in recorded], dtype=np.float64),
            )
            tails.update(
                over_10cm=failures.over_10cm,
                over_20cm=failures.over_20cm,
                saturated_fraction=failures.saturated,
            )
        std = float(cost.std(ddof=1)) if n > 1 else None
        out.append(
            AlgorithmResult(
                algorithm=algorithm,
                n=n,
                mean=float(cost.mean()) if n else None,
                std=std,
                ci95=1.96 * std / math.sqrt(n) if std is not None else None,
                **tails,
                cost_total=cost.tolist(),
                deadline_misses=sum(t.deadline_misses for t in rows),
            )
        )
    return out


def results_csv(config: RunCreate, trials: Sequence[TrialPublic]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["algorithm", "n", "mean", "std", "ci95", *FAILURE_FIELDS, "deadline_misses"])
    for r in algorithm_results(config, trials):
        writer.writerow(
            [
                r.algorithm.value, r.n, _num(r.mean), _num(r.std), _num(r.ci95),
                *(_num(getattr(r, k)) for k in FAILURE_FIELDS), r.deadline_misses,
            ]
        )  # fmt: skip
    return buffer.getvalue()


def trials_csv(trials: Sequence[TrialPublic]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TRIAL_COLUMNS)
    for t in trials:
        writer.writerow([getattr(t, c) for c in TRIAL_COLUMNS])
    return buffer.getvalue()


def _num(value: float | None) -> str:
    return "" if value is None else repr(value)


def step_table(result: ClosedLoopResult, lane: int) -> dict[str, np.ndarray]:
    """Per step t of one lane: EE pose s(t), human pose r(t), base, the transition cost
    t -> t+1 and its running sum (the last one is C_total), and the planning time."""
    cost = result.step_cost[lane]
    return {
        "ee": result.ee_poses[lane],
        "r": result.references[lane],
        "base_xy": result.bases[lane],
        "cost": np.concatenate([[0.0], cost]),
        "accumulated": np.concatenate([[0.0], np.cumsum(cost)]),
        "plan_us": np.concatenate([[np.nan], result.plan_seconds * 1e6]),
        "deadline_met": np.concatenate([[True], ~result.late(DT_S)]),
    }


def write_trial_artifacts(
    out: Path,
    config: RunCreate,
    kinematics: FetchKinematics,
    finished: Sequence[tuple[Sequence[Lane], ClosedLoopResult]],
) -> list[ArtifactName]:
    """steps.csv, paths.png and cost.png of the finished batches (none if there is none)."""
    tables = [
        (lane.variant.value, lane.trial, step_table(result, i))
        for lanes, result in finished
        for i, lane in enumerate(lanes)
    ]
    if not tables:
        return []
    with (out / ArtifactName.STEPS.value).open("w", newline="") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(
            ["algorithm", "trial", "step"]
            + [f"ee_{a}" for a in POSE_AXES]
            + [f"r_{a}" for a in POSE_AXES]
            + ["base_x", "base_y", "cost", "accumulated_cost", "plan_us", "deadline_met"]
        )
        for algorithm, trial, table in tables:
            for t in range(len(table["ee"])):
                plan_us = table["plan_us"][t]
                writer.writerow(
                    [algorithm, trial, t, *table["ee"][t].tolist(), *table["r"][t].tolist(),
                     *table["base_xy"][t].tolist(), table["cost"][t], table["accumulated"][t],
                     "" if np.isnan(plan_us) else plan_us, bool(table["deadline_met"][t])]
                )  # fmt: skip
    nominal = config.spec().nominal(kinematics)
    title = f"Trajectory {config.spec().trajectory_name}, q = {config.q:g}"
    _plot_paths(out / ArtifactName.PATHS.value, nominal, tables, title)
    _plot_cost(out / ArtifactName.COST.value, tables, title)
    return [ArtifactName.STEPS, ArtifactName.PATHS, ArtifactName.COST]


def _plot_paths(
    path: Path,
    nominal: np.ndarray,
    tables: Sequence[tuple[str, int, dict[str, np.ndarray]]],
    title: str,
) -> None:
    """x-y and x-z views: nominal r̃, the human's handle r of each trial, the EE paths."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    colors: dict[str, str] = {}
    for ax, (j, label) in zip(axes, [(1, "y [m]"), (2, "z [m]")], strict=True):
        humans: set[int] = set()  # trial k of every algorithm meets the same human
        for algorithm, trial, table in tables:
            color = colors.setdefault(algorithm, f"C{len(colors)}")
            first = trial == min(t for a, t, _ in tables if a == algorithm)
            ax.plot(table["ee"][:, 0], table["ee"][:, j], color=color, lw=1, alpha=0.8,
                    label=f"EE, {algorithm}" if first else None)  # fmt: skip
            if trial not in humans:
                ax.plot(table["r"][:, 0], table["r"][:, j], color="0.5", lw=0.8, ls=":",
                        label="human r" if not humans else None)  # fmt: skip
                humans.add(trial)
        ax.plot(nominal[:, 0], nominal[:, j], "k--", lw=1, label="nominal r̃")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{title}: tracked paths")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_cost(
    path: Path, tables: Sequence[tuple[str, int, dict[str, np.ndarray]]], title: str
) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    colors: dict[str, Any] = {}
    for algorithm, trial, table in tables:
        steps = np.arange(len(table["accumulated"])) * 0.1
        color = colors.setdefault(algorithm, f"C{len(colors)}")
        label = algorithm if trial == min(t for a, t, _ in tables if a == algorithm) else None
        ax.plot(steps, table["accumulated"], color=color, lw=1, alpha=0.8, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("accumulated cost")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: accumulated cost per trial")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
