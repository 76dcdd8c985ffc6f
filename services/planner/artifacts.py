"""What a run leaves behind: its results table, per-step traces and figures.

``results.csv`` and ``trials.csv`` are made from the database on request (they are always
there and always agree with ``GET /runs/{id}``); ``steps.csv``, ``paths.png`` and
``cost.png`` are written when the run ends, from the states and human poses its trials
published. The accumulated cost of ``steps.csv`` is recomputed from those messages with the
same transition costs the planner sums, so its last value is the trial's C_total.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt
import numpy as np

from cotransport.numerics.closed_loop import transition_costs
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import trajectory

from .models import AlgorithmResult, ArtifactName, RunCreate
from .runs import RunResult
from .store import TrialRow

POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
TRIAL_COLUMNS = (
    "algorithm", "trial", "cost_total", "tracking", "input", "pose", "steps", "deadline_misses",
)  # fmt: skip


def algorithm_results(config: RunCreate, trials: Sequence[TrialRow]) -> list[AlgorithmResult]:
    """Mean, sample std and 95 % half-width (1.96·std/√n, as Table I) of C_total."""
    out = []
    for algorithm in config.algorithms:
        rows = sorted((t for t in trials if t.algorithm == algorithm.value), key=lambda t: t.trial)
        cost = np.array([t.cost_total for t in rows])
        n = len(cost)
        std = float(cost.std(ddof=1)) if n > 1 else None
        out.append(
            AlgorithmResult(
                algorithm=algorithm,
                n=n,
                mean=float(cost.mean()) if n else None,
                std=std,
                ci95=1.96 * std / math.sqrt(n) if std is not None else None,
                cost_total=cost.tolist(),
                deadline_misses=sum(t.deadline_misses for t in rows),
            )
        )
    return out


def results_csv(config: RunCreate, trials: Sequence[TrialRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["algorithm", "n", "mean", "std", "ci95", "deadline_misses"])
    for r in algorithm_results(config, trials):
        writer.writerow(
            [r.algorithm.value, r.n, _num(r.mean), _num(r.std), _num(r.ci95), r.deadline_misses]
        )
    return buffer.getvalue()


def trials_csv(trials: Sequence[TrialRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(TRIAL_COLUMNS)
    for t in trials:
        writer.writerow([getattr(t, c) for c in TRIAL_COLUMNS])
    return buffer.getvalue()


def _num(value: float | None) -> str:
    return "" if value is None else repr(value)


def step_table(
    weights: CostWeights, result: RunResult, states: dict[int, Any], humans: dict[int, Any]
) -> dict[str, np.ndarray]:
    """Per step t: EE pose s(t), human pose r(t), the transition cost t -> t+1 and its
    running sum (the last one is C_total); steps whose messages were lost are left out."""
    T = result.steps + 1
    if any(t not in states or t not in humans for t in range(T)):
        raise KeyError("a state or human message of the trial was not received")
    ee = np.array([states[t]["ee_pose"] for t in range(T)])  # (T, 6)
    r = np.array([humans[t]["pose"] for t in range(T)])  # (T, 6)
    theta = np.array([states[t]["theta"] for t in range(T)])  # (T, 8)
    u = np.array([states[t]["u_executed"] for t in range(1, T)])  # (T-1, 9)
    theta_bar = np.array([rec["theta_bar"] for rec in result.records])  # (T-1, 8)
    parts = transition_costs(weights, ee[1:], r[1:], u, theta_bar, theta[:-1])
    cost = parts[0] + parts[1] + parts[2]
    return {
        "ee": ee,
        "r": r,
        "base_xy": np.array([states[t]["base_xy"] for t in range(T)]),
        "cost": np.concatenate([[0.0], cost]),
        "accumulated": np.concatenate([[0.0], np.cumsum(cost)]),
        "plan_us": np.array([np.nan, *(rec["plan_us"] for rec in result.records)]),
        "deadline_met": np.array([True, *(rec["deadline_met"] for rec in result.records)]),
    }


def write_trial_artifacts(
    out: Path,
    config: RunCreate,
    weights: CostWeights,
    kinematics: FetchKinematics,
    finished: Sequence[tuple[str, int, RunResult, Any]],
) -> list[ArtifactName]:
    """steps.csv, paths.png and cost.png of the finished trials (none if there is none)."""
    tables = []
    for algorithm, trial, result, trace in finished:
        try:
            tables.append(
                (algorithm, trial, step_table(weights, result, trace.states, trace.humans))
            )
        except KeyError:
            continue  # a message lost to the network: that trial has no trace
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
    nominal = trajectory(
        config.trajectory.value, kinematics.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    ).poses[: config.points()]
    title = f"Trajectory {config.trajectory.value}, q = {config.q:g}"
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
