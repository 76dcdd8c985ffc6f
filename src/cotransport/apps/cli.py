"""The ``cotransport`` command: closed-loop runs and benchmarks."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.apps.plots import plot_paths
from cotransport.errors import CotransportError, ParameterError
from cotransport.numerics.closed_loop import run_closed_loop
from cotransport.numerics.dare import SIGMA_CONVENTIONS, CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import PlannerConfig, Sampling, Variant
from cotransport.numerics.trajectories import TRAJECTORIES, trajectory


def _variants(text: str) -> list[Variant]:
    return [Variant.parse(name.strip()) for name in text.split(",") if name.strip()]


def add_problem_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by commands that set up a closed-loop problem."""
    parser.add_argument("--trajectory", default="A", help=f"one of {sorted(TRAJECTORIES)}")
    parser.add_argument("--Q", type=float, default=1000.0, help="Q = Q·I6 (default 1000)")
    parser.add_argument("--q", type=float, default=0.4, help="disturbance strength q")
    parser.add_argument(
        "--sigma",
        default="std",
        choices=SIGMA_CONVENTIONS,
        help="how to read Σ = q·diag(0.015, 0.025, 0.015): as standard deviations in m "
        "(default) or literally as a covariance in m² (see dare.sigma_from_q)",
    )
    parser.add_argument("--horizon", type=int, default=8, help="MPC horizon H (default 8)")
    parser.add_argument("--candidates", type=int, default=12, help="|Θ| (default 12)")
    parser.add_argument("--radius", type=float, default=0.05, help="sampling radius ρ (rad)")
    parser.add_argument("--sampling", default="random", choices=[s.value for s in Sampling])
    parser.add_argument("--seed", type=int, default=0)


def cmd_run(args: argparse.Namespace) -> int:
    """One or more trials of each algorithm along a trajectory (nominal r̃), in process."""
    variants = _variants(args.algorithms)
    if not variants:
        raise ParameterError("--algorithms", "at least one algorithm name")
    if args.trials < 1:
        raise ParameterError("--trials", "an integer >= 1", args.trials)
    out = Path(args.out)
    kin = FetchKinematics()
    theta_start = np.array(CARRY_POSTURE)
    traj = trajectory(args.trajectory, kin.ee_pose(np.zeros(2), theta_start))
    weights = CostWeights.paper(args.Q, args.q, sigma=args.sigma)
    configs = {
        v: PlannerConfig(
            weights=weights,
            variant=v,
            horizon=args.horizon,
            n_candidates=args.candidates,
            radius_rad=args.radius,
            sampling=Sampling.parse(args.sampling),
        )
        for v in variants
    }
    out.mkdir(parents=True, exist_ok=True)
    randomness = trial_randomness(
        args.seed, range(args.trials), weights.Sigma, len(traj.poses), args.candidates
    )
    print(
        f"trajectory {traj.name} (nominal), Q = {args.Q:g}·I6, q = {args.q:g} "
        f"(Σ read as {args.sigma}), H = {args.horizon}, {args.trials} trial(s), "
        f"seed {args.seed}"
    )
    summary: dict[str, dict[str, float]] = {}
    paths = {}
    for variant, config in configs.items():
        started = time.perf_counter()
        result = run_closed_loop(kin, config, traj.poses, theta_start, randomness)
        elapsed = time.perf_counter() - started
        summary[variant.value] = {
            "C_total": float(result.cost_total.mean()),
            "tracking": float(result.tracking_cost.mean()),
            "input": float(result.input_cost.mean()),
            "pose": float(result.pose_cost.mean()),
            "plan_step_median_us": float(np.median(result.plan_seconds) * 1e6),
            "seconds": elapsed,
        }
        paths[variant.value] = result.ee_poses
        row = summary[variant.value]
        print(
            f"  {variant.value:7s} C_total = {row['C_total']:9.2f}  (tracking "
            f"{row['tracking']:.2f}, input {row['input']:.2f}, pose {row['pose']:.3f}) "
            f"in {elapsed:.1f} s"
        )
    plot = plot_paths(
        out / f"paths_{traj.name}.png",
        traj.poses,
        paths,
        f"Trajectory {traj.name}, Q = {args.Q:g}·I, q = {args.q:g}",
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {plot} and {out / 'summary.json'}")
    return 0


def cmd_stack(args: argparse.Namespace) -> int:
    """Start the whole stack locally, run trials through it, shut it down."""
    code, _ = run_through_stack(args)
    return code


def run_through_stack(args: argparse.Namespace) -> tuple[int, list[dict[str, Any]]]:
    """Trials through a local stack; returns the exit status and one result per trial."""
    import subprocess

    from cotransport.apps.stack import local_stack

    if args.trials < 1:
        raise ParameterError("--trials", "an integer >= 1", args.trials)
    _variants(args.algorithms)  # fail before anything starts
    log_dir = Path(args.out) / "logs"
    started = time.perf_counter()
    results: list[dict[str, Any]] = []
    with local_stack(log_dir, workers=args.workers) as stack:
        print(
            f"stack up: router {stack.endpoint}, sim, predictor, {args.workers} pose "
            f"worker(s) (logs in {log_dir})",
            flush=True,
        )
        planner = [
            sys.executable, "-m", "cotransport.services.planner", "run", "--json",
            "--connect", stack.endpoint, "--workers", str(args.workers),
            "--trajectory", args.trajectory, "--algorithms", args.algorithms,
            "--trials", str(args.trials), "--Q", str(args.Q), "--q", str(args.q),
            "--sigma", args.sigma, "--horizon", str(args.horizon),
            "--candidates", str(args.candidates), "--seed", str(args.seed),
            "--backend", args.backend,
        ]  # fmt: skip
        proc = subprocess.Popen(planner, stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            row = json.loads(line)
            results.append(row)
            print(
                f"  {row['variant']:7s} trial {row['trial']}: C_total = {row['cost_total']:9.2f} "
                f"({row['steps']} steps, {row['deadline_misses']} deadline misses, "
                f"{100 * float(row['scored_by_workers']):.0f} % of candidates scored by workers)",
                flush=True,
            )
        code = proc.wait()
        pids = [p.pid for p in stack.processes.values()]
    left = [pid for pid in pids if _pid_alive(pid)]
    print(
        f"stack down after {time.perf_counter() - started:.1f} s; "
        f"{len(pids)} processes stopped, {len(left)} left"
    )
    return (code if not left else 1), results


def _pid_alive(pid: int) -> bool:
    from cotransport.apps.stack import pid_alive

    return pid_alive(pid)


def cmd_table1(args: argparse.Namespace) -> int:
    """The paper's Table I: sweep (resumable), then table1.csv, table1.md and figures."""
    from cotransport.apps import report
    from cotransport.apps.experiments import SweepConfig, run_sweep, summarize

    config = SweepConfig(
        trials=args.trials,
        seed=args.seed,
        backend=args.backend,
        sigma=args.sigma,
        radius_rad=args.radius,
        sampling=Sampling.parse(args.sampling).value,
        chunk=min(args.chunk, args.trials) if args.trials >= 1 else args.chunk,
        weights=args.lstm_weights or "",
    )
    out = Path(args.out)
    started = time.perf_counter()
    print(
        f"Table I: {len(config.cells)} cells x {len(config.algorithms)} algorithms x "
        f"{config.trials} trials, {config.backend} backend -> {out}",
        flush=True,
    )
    units = run_sweep(out, config, jobs=args.jobs, progress=lambda s: print(s, flush=True))
    seconds = time.perf_counter() - started
    rows = summarize(config, units)
    report.write_csv(out / "table1.csv", rows)
    report.write_markdown(out / "table1.md", config, rows, seconds, units)
    figures = [
        report.figure_paths(out, config, units),
        report.figure_accumulated_cost(out, config, units),
        report.figure_step_time(out),
    ]
    print(f"sweep took {seconds:.1f} s; wrote {out / 'table1.csv'}, {out / 'table1.md'}")
    for figure in figures:
        print(f"wrote {figure}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a small Table I in process, then trials through the embedded stack."""
    from cotransport.apps.experiments import Cell, SweepConfig, unit_name

    out = Path(args.out)
    table = build_parser().parse_args(
        ["table1", "--trials", str(args.trials), "--out", str(out / "table1")]
    )
    cmd_table1(table)
    print("\nThe same trials through the distributed stack (trajectory A, nominal, H = 8):")
    stack = build_parser().parse_args(["stack", "--trials", "1", "--out", str(out / "stack")])
    code, results = run_through_stack(stack)
    config = SweepConfig(trials=args.trials, chunk=min(25, args.trials))
    cell = Cell("A", "N", 1000.0, 0.4)
    for row in results:
        chunk = config.chunks()[0]
        unit = np.load(
            out / "table1" / "units" / f"{unit_name(cell, str(row['variant']), chunk)}.npz"
        )
        expected = float(unit["cost_total"][0])
        print(
            f"  {row['variant']}: distributed {row['cost_total']:.6f}, in process {expected:.6f}"
            f" (difference {abs(float(row['cost_total']) - expected):.1e})"
        )
    return code


def cmd_bench_distributed(args: argparse.Namespace) -> int:
    from cotransport.apps.bench_distributed import run

    run(Path(args.json) if args.json else None, repeats=args.repeats)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from cotransport.apps.bench import run_benchmark

    run_benchmark(json_path=Path(args.json) if args.json else None, repeats=args.repeats)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="closed-loop trials in process (kinematic backend)")
    add_problem_arguments(run)
    run.add_argument("--algorithms", default="PO-HU,NPO-HU", help="comma-separated variants")
    run.add_argument("--trials", type=int, default=1)
    run.add_argument("--out", default="results/run", help="output directory")
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="the main job: a small Table I, then the stack")
    demo.add_argument("--trials", type=int, default=3)
    demo.add_argument("--out", default="results/demo")
    demo.set_defaults(func=cmd_demo)

    stack = sub.add_parser(
        "stack", help="start the services locally, run trials through them, stop them"
    )
    add_problem_arguments(stack)
    stack.add_argument("--algorithms", default="PO-HU,NPO-HU")
    stack.add_argument("--trials", type=int, default=1)
    stack.add_argument("--workers", type=int, default=2, help="pose workers (default 2)")
    stack.add_argument("--backend", default="kinematic", choices=["kinematic", "mujoco"])
    stack.add_argument("--out", default="results/stack", help="where the service logs go")
    stack.set_defaults(func=cmd_stack)

    table1 = sub.add_parser("table1", help="reproduce the paper's Table I and figures")
    table1.add_argument("--trials", type=int, default=100, help="trials per entry (100)")
    table1.add_argument("--backend", default="kinematic", help="kinematic or mujoco")
    table1.add_argument("--out", default="results/table1")
    table1.add_argument("--seed", type=int, default=0)
    table1.add_argument("--sigma", default="std", choices=SIGMA_CONVENTIONS)
    table1.add_argument("--radius", type=float, default=0.05, help="sampling radius (rad)")
    table1.add_argument("--sampling", default="random", choices=[s.value for s in Sampling])
    table1.add_argument("--chunk", type=int, default=25, help="trials per unit of work")
    table1.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    table1.add_argument("--lstm-weights", help="LSTM weights for the P cells (default: shipped)")
    table1.set_defaults(func=cmd_table1)

    bench = sub.add_parser("bench", help="planning-step benchmark (prints figures, ratios)")
    bench.add_argument("--json", help="also write the headline figures to this file")
    bench.add_argument("--repeats", type=int, default=300, help="timed repetitions")
    bench.set_defaults(func=cmd_bench)

    distributed = sub.add_parser(
        "bench-distributed", help="planning step over Zenoh with 1 and 2 pose workers"
    )
    distributed.add_argument("--json", help="also write the figures to this file")
    distributed.add_argument("--repeats", type=int, default=400)
    distributed.set_defaults(func=cmd_bench_distributed)

    from cotransport.numerics.prediction import add_subcommands

    add_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CotransportError as exc:
        print(f"cotransport: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"cotransport: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
