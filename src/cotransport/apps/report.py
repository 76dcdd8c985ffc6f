"""Table I report: ``table1.csv``, ``table1.md`` beside the paper, and Figures 3-5."""

from __future__ import annotations

import csv
import time
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.apps import claims
from cotransport.apps.disturbance_term import disturbance_spread, replayable
from cotransport.apps.experiments import ACCOUNTINGS, FIGURE_CELL, Sweep, unit_name
from cotransport.apps.stats import paired_signed_rank
from cotransport.extras import requires_extra
from cotransport.numerics.candidates import DESIGNS, DesignName
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import Planner, Variant
from cotransport.numerics.trajectories import N_POINTS, trajectory
from cotransport.spec import Cell, RunSpec

with requires_extra("plots", "figures"):
    import matplotlib

    matplotlib.use("Agg")

    import matplotlib.pyplot as plt

#: A signed-rank p below this is marked.
SIGNIFICANT = 0.05
#: |Θ| in the paper's experiments, θ₀ included.
PAPER_CANDIDATES = 12
COLUMNS = (
    "traj", "Q", "q", "algorithm", "accounting", "mean", "std", "ci95", "n", "median", "p95",
    "max", "over_10cm", "over_20cm", "saturated_fraction", "design",
)  # fmt: skip


def design_label(run: RunSpec) -> str:
    """What the design's column is: the paper's reproduction, or ours."""
    if run.candidate_design() != DESIGNS[DesignName.PAPER]:
        return " (ours, not the paper's: Table I run with this design)"
    if run.candidates != PAPER_CANDIDATES:
        return f" (the paper's sampling, but {run.candidates} candidates, not its 12)"
    return " (the paper's: 12 candidates, θ₀ ± U(−0.05, 0.05), greedy; its reproduction)"


def paper_table() -> dict[tuple[str, float, float], dict[str, float]]:
    """The paper's Table I: (traj, Q, q) -> algorithm -> mean C_total over 100 trials."""
    text = (files("cotransport") / "assets" / "paper_table1.csv").read_text()
    table = {}
    for row in csv.DictReader(text.splitlines()):
        key = (row["traj"], float(row["Q"]), float(row["q"]))
        table[key] = {a: float(row[a]) for a in ("PO-HU", "pPO-HU", "NPO-HU", "PO-NHU")}
    return table


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()}
            )


def lower_bound(Q: float, q: float, sigma: str, n_points: int = N_POINTS) -> float:
    """E[C_total] >= (T−1)·tr(Q_pos Σ): every step's fresh disturbance is unpredictable."""
    weights = CostWeights.paper(Q, q, sigma=sigma)
    return (n_points - 1) * float(np.trace(weights.Q[:3, :3] @ weights.Sigma))


def write_markdown(
    path: Path,
    sweep: Sweep,
    rows: list[dict[str, Any]],
    seconds: float,
    units: dict[str, dict[str, Any]],
) -> None:
    paper = paper_table()
    by_cell: dict[tuple[str, float, float], dict[str, dict[str, Any]]] = {}
    executed: dict[tuple[str, float, float], dict[str, dict[str, Any]]] = {}
    for row in rows:
        table = by_cell if row["accounting"] == "paper" else executed
        table.setdefault((row["traj"], row["Q"], row["q"]), {})[row["algorithm"]] = row
    run = sweep.run
    algs = [a.value for a in run.algorithms]
    lines = [
        "# Table I: C_total, ours beside the paper's",
        "",
        f"{run.trials} trials per entry, seed {run.seed}, {run.backend} backend, Σ read "
        f"as `{run.sigma}`, candidate design `{run.design_name}`{design_label(run)}; "
        f"computed in {seconds:.0f} s. Ours: mean ± 95 % CI (paper's mean in brackets). "
        "**Bold**: the best of the row."
        + "".join(
            f" {ours} stands in for the paper's {theirs}."
            for ours, theirs in dict.fromkeys((c.name, c.paper_name) for c in sweep.cells)
            if ours != theirs
        ),
        "",
        "C_total in the paper's accounting: ‖e‖²_Q + ‖u‖²_R + κ‖θ̄ − θ‖² with u the MPC's",
        "input u*(0), the pose change paid through κ. The second table charges the executed",
        "command instead (`executed`: u*(0) plus the pose change (θ̄ − θ)/τ, so a pose change",
        "is also paid through R).",
        "",
        "| cell | Q | q | " + " | ".join(algs) + " | best (ours) | best (paper) | bound |",
        "|---|---|---|" + "---|" * len(algs) + "---|---|---|",
    ]
    not_po_hu = []
    paper_row = {c.name: c.paper_name for c in sweep.cells}
    for (traj, Q, q), entries in by_cell.items():
        best = min(entries, key=lambda a: entries[a]["mean"])
        theirs = paper.get((paper_row.get(traj, traj), Q, q), {})
        best_paper = min(theirs, key=theirs.__getitem__) if theirs else "-"
        cells = []
        for a in algs:
            e = entries[a]
            text = f"{e['mean']:.1f} ± {e['ci95']:.1f}"
            if a == best:
                text = f"**{text}**"
            if a in theirs:
                text += f" ({theirs[a]:.0f})"
            cells.append(text)
        bound = lower_bound(Q, q, run.sigma, run.points())
        lines.append(
            f"| {traj} | {Q:g} | {q:g} | " + " | ".join(cells) + f" | {best} | {best_paper} | "
            f"{bound:.0f} |"
        )
        if "PO-HU" in entries and best != "PO-HU":
            not_po_hu.append((traj, Q, q, best, entries))
    lines += [
        "",
        "`bound`: the first-principles floor (T−1)·tr(Q_pos Σ) on the expected C_total: the",
        "disturbance of the coming step cannot be anticipated, whatever the controller.",
        "",
        "### Charging the executed commands",
        "",
        "| cell | Q | q | " + " | ".join(algs) + " | best |",
        "|---|---|---|" + "---|" * len(algs) + "---|",
    ]
    for (traj, Q, q), entries in executed.items():
        best = min(entries, key=lambda a: entries[a]["mean"])
        cells = [f"{entries[a]['mean']:.1f} ± {entries[a]['ci95']:.1f}" for a in algs]
        lines.append(f"| {traj} | {Q:g} | {q:g} | " + " | ".join(cells) + f" | {best} |")
    lines += [
        "",
        "### Failures",
        "",
        "C_total's tails in the paper's accounting, and how often the person at the other",
        "end was pulled or pushed: the share of trials whose EE position error ever exceeded",
        "10 and 20 cm (above 20 cm: a failure), and the share of steps with an actuator at",
        "its speed cap or a joint at a position limit.",
        "",
        "| cell | Q | q | algorithm | median | mean | p95 | max | > 10 cm | > 20 cm | saturated |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (traj, Q, q), entries in by_cell.items():
        for a in algs:
            e = entries[a]
            lines.append(
                f"| {traj} | {Q:g} | {q:g} | {a} | {e['median']:.1f} | {e['mean']:.1f} | "
                f"{e['p95']:.1f} | {e['max']:.1f} | {100 * e['over_10cm']:.0f} % | "
                f"{100 * e['over_20cm']:.0f} % | {100 * e['saturated_fraction']:.1f} % |"
            )
    lines += [
        "",
        "## Paired differences",
        "",
        "Every algorithm meets the same humans (trial i draws from (seed, i)), so the",
        "differences are paired: PO-HU minus each baseline, mean ± 95 % CI of the per-trial",
        "difference and the two-sided p of the Wilcoxon signed-rank test (which the tails do",
        "not dominate); negative means PO-HU is better, `*` marks a CI that excludes 0, `†`",
        "a signed-rank p below 0.05.",
        "",
        "| cell | Q | q | accounting | "
        + " | ".join(f"PO-HU − {a}" for a in algs if a != "PO-HU")
        + " |",
        "|---|---|---|---|" + "---|" * (len(algs) - 1),
    ]
    tails = []
    for cell in sweep.cells:
        for accounting, key in ACCOUNTINGS.items():
            costs = {a: _figure_units(sweep, units, cell, a, key) for a in algs}
            if "PO-HU" in costs:
                diffs = []
                for a in algs:
                    if a == "PO-HU":
                        continue
                    test = paired_signed_rank(costs["PO-HU"], costs[a])
                    ci = test.ci95 if len(costs[a]) > 1 else 0.0
                    star = "*" if abs(test.mean) > ci else ""
                    dagger = "†" if test.p_value < SIGNIFICANT else ""
                    diffs.append(
                        f"{test.mean:+.1f} ± {ci:.1f}{star} (p {test.p_value:.2g}){dagger}"
                    )
                lines.append(
                    f"| {cell.name} | {cell.spec.Q:g} | {cell.spec.q:g} | {accounting} | "
                    + " | ".join(diffs)
                    + " |"
                )
            if accounting != "paper":
                continue
            for a, c in costs.items():
                worst = int(np.argmax(c))
                if c[worst] > 10 * np.median(c):
                    tails.append((cell, a, worst, c[worst], float(np.median(c))))
    lines += ["", "## Where PO-HU is not the best", ""]
    if not not_po_hu:
        lines.append("PO-HU has the lowest mean C_total in every cell.")
    for traj, Q, q, best, entries in not_po_hu:
        po, win = entries["PO-HU"], entries[best]
        lines.append(
            f"- {traj}, Q = {Q:g}, q = {q:g}: {best} {win['mean']:.1f} against PO-HU "
            f"{po['mean']:.1f}; joint-limit activity PO-HU "
            f"{100 * po['joint_limit_fraction']:.1f} % "
            f"of steps, {best} {100 * win['joint_limit_fraction']:.1f} %; pose-change cost "
            f"PO-HU {po['pose_cost']:.2f}."
        )
    lines += [
        "",
        "## Heavy tails",
        "",
        "The disturbance is a random walk that is never pulled back: over 50 s it can carry",
        "the human's handle out of the arm's reach (below the floor, at q = 0.7). Such a trial",
        "costs tens of times the median and dominates a mean.",
        "",
    ]
    if not tails:
        lines.append("No trial cost more than 10 times its entry's median.")
    for cell, a, worst, value, median in tails:
        lines.append(
            f"- {cell.name}, Q = {cell.spec.Q:g}, q = {cell.spec.q:g}, {a}: trial {worst} cost "
            f"{value:.0f}, {value / median:.0f} times the median {median:.0f}."
        )
    lines += ["", *claims.markdown(claims.check_claims(sweep, units))]
    lines += _disturbance_term(sweep)
    path.write_text("\n".join(lines) + "\n")


#: PO-HU trials replayed for the disturbance term's spread (a few seconds).
SPREAD_TRIALS = 3


def _disturbance_term(sweep: Sweep) -> list[str]:
    """Whether PO-HU and PO-NHU can differ at all, on the figure cell's nominal setting."""
    cell = sweep.figure_cell()
    if cell is None or not replayable(cell.spec):
        return []
    spread = disturbance_spread(cell.spec, SPREAD_TRIALS)
    return [
        "",
        "### The disturbance term",
        "",
        f"PO-HU and PO-NHU differ only by the disturbance term Σ tr(S P(k+1)) of J*. Along "
        f"{SPREAD_TRIALS} PO-HU trials of {cell.name} (Q = {cell.spec.Q:g}·I, q = "
        f"{cell.spec.q:g}, design `{cell.spec.design_name}`), every 5th step: {spread}.",
    ]


def _figure_units(
    sweep: Sweep, units: dict[str, dict[str, Any]], cell: Cell, algorithm: str, key: str
) -> np.ndarray:
    return np.concatenate(
        [units[unit_name(cell, algorithm, t)][key] for t in sweep.chunks()], axis=0
    )


def figure_paths(out: Path, sweep: Sweep, units: dict[str, dict[str, Any]]) -> Path | None:
    """Fig. 3: x-y and x-z dot clouds of the tracked paths (Q = 1000·I, q = 0.4); None if
    the sweep has no cell at those weights."""
    at = [c.spec for c in sweep.cells if (c.spec.Q, c.spec.q) == tuple(FIGURE_CELL.values())]
    names = list(dict.fromkeys((spec.trajectory, spec.reference) for spec in at))
    if not names:
        return None
    fig, axes = plt.subplots(2, len(names), figsize=(4.5 * len(names), 7), squeeze=False)
    kin = FetchKinematics()
    for col, (traj, ref) in enumerate(names):
        cell = sweep.cell(traj, ref, FIGURE_CELL["Q"], FIGURE_CELL["q"])
        nominal = cell.spec.nominal(kin)
        for algorithm in sweep.run.algorithms:
            ee = _figure_units(sweep, units, cell, algorithm, "ee_positions")[:20]
            for row, j in enumerate((1, 2)):
                axes[row, col].scatter(
                    ee[..., 0].ravel(), ee[..., j].ravel(), s=0.5, alpha=0.25, label=algorithm.value
                )
        for row, (j, label) in enumerate(((1, "y [m]"), (2, "z [m]"))):
            ax = axes[row, col]
            ax.plot(nominal[:, 0], nominal[:, j], "k--", lw=1, label="nominal r̃")
            ax.set_xlabel("x [m]")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, col].set_title(f"{cell.name}")
    axes[0, 0].legend(markerscale=10, fontsize=7)
    fig.suptitle("Tracked EE paths, Q = 1000·I, q = 0.4 (up to 20 trials per algorithm)")
    fig.tight_layout()
    path = out / "fig3_paths.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_accumulated_cost(
    out: Path, sweep: Sweep, units: dict[str, dict[str, Any]]
) -> Path | None:
    """Fig. 4: accumulated cost over time and per-step cost, A_N, Q = 1000·I, q = 0.4 (or
    the sweep's figure cell); None without one."""
    cell = sweep.figure_cell()
    if cell is None:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for algorithm in sweep.run.algorithms:
        step_cost = _figure_units(sweep, units, cell, algorithm, "step_cost")
        t = np.arange(1, step_cost.shape[1] + 1) * 0.1
        top.plot(t, step_cost.cumsum(axis=1).mean(axis=0), label=algorithm.value)
        bottom.plot(t, step_cost.mean(axis=0), lw=0.8, label=algorithm.value)
    top.set_ylabel("accumulated cost")
    bottom.set_ylabel("cost per step")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend()
    top.set_title(f"{cell.name}, Q = 1000·I, q = 0.4, mean over {sweep.run.trials} trials")
    fig.tight_layout()
    path = out / "fig4_accumulated_cost.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def step_times(
    horizons: tuple[int, ...] = (1, 2, 3, 5, 8, 12), repeats: int = 200
) -> dict[str, list[float]]:
    """Median time of one planning step (one trial, 12 candidates) per algorithm and H (µs)."""
    kin = FetchKinematics()
    theta0 = np.array([CARRY_POSTURE])
    start = kin.ee_pose(np.zeros(2), theta0[0])
    poses = trajectory("A", start).poses
    rng = np.random.default_rng(0)
    out: dict[str, list[float]] = {}
    for variant in Variant:
        medians = []
        for H in horizons:
            spec = RunSpec(horizon=H, design=DesignName.PAPER)  # Table I's design
            planner = Planner(kin, spec.planner_config(variant, CostWeights.paper(1000, 0.4)))
            r = poses[None, 100 : 100 + H + 1]
            noise = rng.uniform(-1, 1, (repeats, 1, 11, 8))
            times = []
            for i in range(repeats):
                t = time.perf_counter()
                planner.plan(np.zeros((1, 2)), theta0, r, noise[i], i)
                times.append(time.perf_counter() - t)
            medians.append(float(np.median(times) * 1e6))
        out[variant.value] = medians
    out["H"] = [float(h) for h in horizons]
    return out


def figure_step_time(out: Path) -> Path:
    """Fig. 5: execution time of one planning step against the horizon H, |Θ| = 12."""
    times = step_times()
    horizons = times.pop("H")
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, values in times.items():
        ax.plot(horizons, values, "o-", label=name)
    ax.set_xlabel("horizon H")
    ax.set_ylabel("time per planning step [µs] (median)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("One planning step, 12 candidates, one core (incl. Jacobians)")
    fig.tight_layout()
    path = out / "fig5_step_time.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
