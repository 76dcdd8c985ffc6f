"""The ``cotransport`` command: closed-loop runs and benchmarks."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cotransport.apps.options import add_spec_arguments, spec_from_args, trajectory_names
from cotransport.errors import CotransportError
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import LOCAL, Variant
from cotransport.numerics.trajectories import TrajectoryName, read_path_csv
from cotransport.spec import TABLE1_RUN, Experiment, Grid, RunSpec

if TYPE_CHECKING:
    from cotransport.apps.stack import Stack


def describe(spec: RunSpec) -> str:
    """One line that says what a run is."""
    Q = f"{spec.Q:g}·I6" if isinstance(spec.Q, float) else "a 6x6 matrix"
    return (
        f"trajectory {spec.trajectory_name} ({spec.reference}), Q = {Q}, q = {spec.q:g} "
        f"(Σ read as {spec.sigma}), H = {spec.horizon_steps}, {spec.trials} trial(s), "
        f"seed {spec.seed}, {spec.backend} backend"
    )


def cmd_run(args: argparse.Namespace) -> int:
    """Trials of each algorithm, in process (all trials of an algorithm in one batch)."""
    from cotransport.apps.experiments import run_trials
    from cotransport.apps.plots import plot_paths

    spec = spec_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kin = FetchKinematics()
    print(describe(spec))
    summary: dict[str, dict[str, float]] = {}
    paths = {}
    for variant in spec.algorithms:
        started = time.perf_counter()
        result = run_trials(spec, variant, range(spec.trials), kinematics=kin)
        elapsed = time.perf_counter() - started
        summary[variant.value] = {
            "C_total": float(result.cost_total.mean()),
            "C_total_executed": float(result.cost_total_executed.mean()),
            "tracking": float(result.tracking_cost.mean()),
            "input": float(result.input_cost.mean()),
            "input_executed": float(result.executed_input_cost.mean()),
            "pose": float(result.pose_cost.mean()),
            "plan_step_median_us": float(np.median(result.plan_seconds) * 1e6),
            "seconds": elapsed,
        }
        paths[variant.value] = result.ee_poses
        row = summary[variant.value]
        print(
            f"  {variant.value:7s} C_total = {row['C_total']:9.2f}  (tracking "
            f"{row['tracking']:.2f}, input {row['input']:.2f}, pose {row['pose']:.3f}); "
            f"charging the executed commands {row['C_total_executed']:.2f}, in {elapsed:.1f} s"
        )
    nominal = spec.nominal(kin)
    plot = plot_paths(
        out / f"paths_{spec.trajectory_name}.png",
        nominal,
        paths,
        f"Trajectory {spec.trajectory_name}, "
        f"Q = {spec.Q if isinstance(spec.Q, float) else 'matrix'}, q = {spec.q:g}",
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "spec.json").write_text(spec.model_dump_json(indent=2))
    print(f"wrote {plot}, {out / 'summary.json'} and {out / 'spec.json'}")
    return 0


def cmd_stack(args: argparse.Namespace) -> int:
    """Start the whole stack locally, run trials through it, shut it down."""
    viz_port = args.viz_port if args.viz else None
    code, _ = run_through_stack(spec_from_args(args), args.workers, Path(args.out), viz_port)
    return code


def run_through_stack(
    spec: RunSpec,
    workers: int,
    out: Path,
    viz_port: int | None = None,
    then: Callable[[Stack, list[dict[str, Any]]], int] | None = None,
) -> tuple[int, list[dict[str, Any]]]:
    """Trials through a local stack; returns the exit status and one result per trial
    (also written to ``out/trials.jsonl``, one JSON line each). With ``viz_port``, the
    live view serves Foxglove on ws://127.0.0.1:<viz_port> while it runs, and the older
    subprotocol (Lichtblick) on the port after it; ``then(stack, results)`` runs on the same
    stack afterwards (its status counts too)."""
    from cotransport.apps.stack import local_stack, pid_alive

    log_dir = out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    (out / "trials.jsonl").unlink(missing_ok=True)
    started = time.perf_counter()
    v1_port = viz_port + 1 if viz_port is not None else None
    with local_stack(log_dir, workers=workers, viz_port=viz_port, viz_v1_port=v1_port) as stack:
        viz = (
            f", live view on ws://127.0.0.1:{viz_port} (foxglove.websocket.v1 on {v1_port})"
            if viz_port is not None
            else ""
        )
        print(
            f"stack up: router {stack.endpoint}, sim, predictor, {workers} pose "
            f"worker(s){viz} (logs in {log_dir}); {describe(spec)}",
            flush=True,
        )
        code, results = planner_run(stack, spec, workers, out / "trials.jsonl", show=True)
        if then is not None and code == 0:
            code = then(stack, results)
        pids = [p.pid for p in stack.processes.values()]
    left = [pid for pid in pids if pid_alive(pid)]
    print(
        f"stack down after {time.perf_counter() - started:.1f} s; "
        f"{len(pids)} processes stopped, {len(left)} left"
    )
    return (code if not left else 1), results


def planner_run(
    stack: Stack, spec: RunSpec, workers: int, jsonl: Path, show: bool
) -> tuple[int, list[dict[str, Any]]]:
    """``cotransport-planner run`` on the stack: every trial of ``spec`` as one batch. The
    planner service gets the whole specification as JSON: no flag can be lost on the
    way."""
    import subprocess

    from cotransport.runtime.remote import trial_summary

    planner = [
        sys.executable, "-m", "cotransport.services.planner", "run", "--json",
        *stack.zenoh_args(), "--workers", str(workers), "--spec-json", spec.model_dump_json(),
    ]  # fmt: skip
    results: list[dict[str, Any]] = []
    proc = subprocess.Popen(planner, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        row = json.loads(line)
        results.append(row)
        with jsonl.open("a") as stream:
            stream.write(line)
        if show:
            print(f"  {trial_summary(row)}", flush=True)
    return proc.wait(), results


#: The demo's experiment: this many lanes in lockstep (PO-HU on A_N), of this many points.
DEMO_LANES, DEMO_POINTS = 200, 100


def demo_experiment(stack: Stack, workers: int, out: Path) -> int:
    """An experiment's batch through the demo's stack beside the same trials in process:
    throughput, who scored what, and C_total equal."""
    from cotransport.apps.experiments import run_trials

    spec = RunSpec(algorithms=[Variant.PO_HU], trials=DEMO_LANES, n_points=DEMO_POINTS)
    steps = DEMO_LANES * (DEMO_POINTS - 1)
    print(
        f"\nAn experiment through the same stack: {DEMO_LANES} trials of PO-HU on A_N in "
        f"lockstep, one batch ({DEMO_LANES * spec.candidates} candidates a step for the "
        f"workers, {steps:,} trial-steps):",
        flush=True,
    )
    code, rows = planner_run(stack, spec, workers, out / "experiment.jsonl", show=False)
    if code != 0 or len(rows) != DEMO_LANES:
        print(f"  the experiment failed (status {code}); see {stack.log_dir}")
        return code or 1
    started = time.perf_counter()
    inprocess = run_trials(spec, Variant.PO_HU, range(DEMO_LANES))
    inprocess_s = time.perf_counter() - started
    stack_s = float(rows[0]["batch_s"])
    scored_by = rows[0]["scored_by"]
    by_worker = {who: share for who, share in scored_by.items() if who != LOCAL}
    shares = ", ".join(f"{who} {100 * share:.1f} %" for who, share in by_worker.items())
    shares += f"; the planner kept {100 * scored_by.get(LOCAL, 0.0):.1f} %"
    costs = np.array([row["cost_total"] for row in sorted(rows, key=lambda r: r["trial"])])
    difference = float(np.max(np.abs(costs - inprocess.cost_total)))
    print(
        f"  through the stack: {steps / stack_s:,.0f} trial-steps/s ({stack_s:.1f} s); the "
        f"same trials in this one process: {steps / inprocess_s:,.0f} trial-steps/s\n"
        f"  candidates scored: {shares}\n"
        f"  C_total of the {DEMO_LANES} trials against in process: largest difference "
        f"{difference:.1e}",
        flush=True,
    )
    return 0 if difference <= 1e-9 * float(np.max(np.abs(costs))) else 1


#: The grid's fields: table1 sweeps them, so they are not options of the base run.
GRID_FIELDS = ("trajectory", "reference", "Q", "q")


def table1_sweep(args: argparse.Namespace) -> Any:
    from cotransport.apps.experiments import Sweep

    if Path(args.trajectory).is_file() or args.trajectory.endswith(".csv"):  # one's own path
        run = spec_from_args(args, TABLE1_RUN, path=read_path_csv(args.trajectory))
        experiment = Experiment(run=run, grid=Grid(trajectory=None))
    else:
        run = spec_from_args(args, TABLE1_RUN)
        experiment = Experiment(run=run, grid=Grid(trajectory=trajectory_names(args.trajectory)))
    chunk = min(args.chunk, run.trials)
    return Sweep(experiment, chunk=chunk, lstm_weights=args.lstm_weights or "")


def cmd_table1(args: argparse.Namespace) -> int:
    """The paper's Table I: sweep (resumable), then table1.csv, table1.md and figures."""
    from cotransport.apps import report
    from cotransport.apps.experiments import run_sweep, summarize

    sweep = table1_sweep(args)
    out = Path(args.out)
    started = time.perf_counter()
    print(
        f"Table I: {len(sweep.cells)} cells x {len(sweep.run.algorithms)} algorithms x "
        f"{sweep.run.trials} trials, {sweep.run.backend} backend -> {out}",
        flush=True,
    )
    units = run_sweep(out, sweep, jobs=args.jobs, progress=lambda s: print(s, flush=True))
    seconds = time.perf_counter() - started
    rows = summarize(sweep, units)
    report.write_csv(out / "table1.csv", rows)
    report.write_markdown(out / "table1.md", sweep, rows, seconds, units)
    figures = [
        report.figure_paths(out, sweep, units),
        report.figure_accumulated_cost(out, sweep, units),
        report.figure_step_time(out),
    ]
    figures = [figure for figure in figures if figure is not None]
    print(f"sweep took {seconds:.1f} s; wrote {out / 'table1.csv'}, {out / 'table1.md'}")
    for figure in figures:
        print(f"wrote {figure}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a small Table I in process, then trials through the embedded stack."""
    from cotransport.apps.experiments import unit_name
    from cotransport.spec import Reference

    out = Path(args.out)
    table = build_parser().parse_args(
        ["table1", "--trials", str(args.trials), "--out", str(out / "table1")]
    )
    cmd_table1(table)
    sweep = table1_sweep(table)
    cell = sweep.cell("A", Reference.NOMINAL, 1000.0, 0.4)
    spec = cell.spec.model_copy(update={"algorithms": RunSpec().algorithms, "trials": 1})
    print(f"\nThe same trials through the distributed stack ({describe(spec)}):")

    def compare_then_experiment(stack: Stack, results: list[dict[str, Any]]) -> int:
        for row in results:
            chunk = sweep.chunks()[0]
            unit = np.load(
                out / "table1" / "units" / f"{unit_name(cell, str(row['variant']), chunk)}.npz"
            )
            expected = float(unit["cost_total"][0])
            print(
                f"  {row['variant']}: distributed {row['cost_total']:.6f}, in process "
                f"{expected:.6f} (difference {abs(float(row['cost_total']) - expected):.1e})"
            )
        print(
            "  (one robot's 12 candidates a step are scored in the planner: that takes less "
            "than a worker's round trip)"
        )
        return demo_experiment(stack, 2, out / "stack")

    code, _ = run_through_stack(spec, 2, out / "stack", then=compare_then_experiment)
    return code


def cmd_bench_experiments(args: argparse.Namespace) -> int:
    from cotransport.apps.bench_experiments import run, table1_over_rest

    if args.table1_trials:
        figures = table1_over_rest(args.table1_trials)
        if args.json:
            Path(args.json).write_text(json.dumps(figures, indent=2))
        return 0
    run(Path(args.json) if args.json else None, repeats=args.repeats, n_points=args.n_points)
    return 0


def cmd_bench_scale(args: argparse.Namespace) -> int:
    from cotransport.apps.bench_scale import run, table1
    from cotransport.apps.hosts import HostsError

    try:
        if args.table1_trials:
            figures = table1(args.table1_trials, int(args.hosts.split(",")[-1]), args.cores)
            if args.json:
                Path(args.json).write_text(json.dumps(figures, indent=2))
            return 0 if figures["equal_to_inprocess"] else 1
        figures = run(
            Path(args.json) if args.json else None,
            host_counts=[int(n) for n in args.hosts.split(",")],
            backends=args.backends.split(","),
            cores=args.cores,
            delay_ms=args.delay_ms,
            scale=args.scale,
            lanes_per_batch=args.lanes,
        )
    except HostsError as exc:
        print(f"cotransport bench-scale: {exc}", file=sys.stderr)
        return 2
    return 0 if figures["equal_to_inprocess"] else 1


def cmd_trajectories(args: argparse.Namespace) -> int:
    """The built-in trajectories and any CSV path given, checked: figures and a picture."""
    from cotransport.apps.plots import plot_trajectories
    from cotransport.numerics.trajectories import DT_S, read_path_csv

    kin = FetchKinematics()
    specs = {name.value: RunSpec(trajectory=name) for name in TrajectoryName}
    specs |= {Path(f).name: RunSpec(path=read_path_csv(f)) for f in args.files}
    poses = {name: spec.nominal(kin) for name, spec in specs.items()}
    for name, p in poses.items():
        step = np.linalg.norm(np.diff(p[:, :3], axis=0), axis=1)
        yaw = np.abs(np.diff(np.unwrap(p[:, 5])))
        print(
            f"{name:12s} {len(p):4d} poses, {(len(p) - 1) * DT_S:5.1f} s, {step.sum():5.2f} m; "
            f"fastest {step.max() / DT_S:.2f} m/s, yaw {yaw.max() / DT_S:.2f} rad/s"
        )
    out = plot_trajectories(Path(args.out) / "trajectories.png", poses)
    print(f"wrote {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from cotransport.apps.bench import run_benchmark

    run_benchmark(json_path=Path(args.json) if args.json else None, repeats=args.repeats)
    return 0


def installed_version() -> str:
    """The installed distribution's version; the source's own when run from a bare tree."""
    try:
        return version("cotransport")
    except PackageNotFoundError:
        from cotransport import __version__

        return f"{__version__} (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {installed_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="closed-loop trials in process")
    add_spec_arguments(run)
    run.add_argument("--out", default="results/run", help="output directory")
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="the main job: a small Table I, then the stack")
    demo.add_argument("--trials", type=int, default=3)
    demo.add_argument("--out", default="results/demo")
    demo.set_defaults(func=cmd_demo)

    stack = sub.add_parser(
        "stack", help="start the services locally, run trials through them, stop them"
    )
    add_spec_arguments(stack)
    stack.add_argument("--workers", type=int, default=2, help="pose workers (default 2)")
    stack.add_argument("--out", default="results/stack", help="where the service logs go")
    stack.add_argument(
        "--viz",
        action="store_true",
        help="also start the live view (cotransport-viz): Foxglove on ws://127.0.0.1:8765, "
        "Lichtblick on ws://127.0.0.1:8766",
    )
    stack.add_argument(
        "--viz-port",
        type=int,
        default=8765,
        help="the live view's port (foxglove.sdk.v1); foxglove.websocket.v1 on the next one",
    )
    stack.set_defaults(func=cmd_stack)

    table1 = sub.add_parser("table1", help="reproduce the paper's Table I and figures")
    add_spec_arguments(table1, exclude=(*GRID_FIELDS, "path"), defaults=TABLE1_RUN)
    table1.add_argument(
        "--trajectory",
        default="A,B",
        help="the trajectories swept: built-in names, comma-separated (A,B: the paper's; "
        "slalom,meander: the first A and B), or one CSV file of one's own "
        "(t,x,y,z,roll,pitch,yaw; `cotransport trajectories FILE` checks it)",
    )
    table1.add_argument("--out", default="results/table1")
    table1.add_argument("--chunk", type=int, default=25, help="trials per unit of work")
    table1.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    table1.add_argument("--lstm-weights", help="LSTM weights for the P cells (default: shipped)")
    table1.set_defaults(func=cmd_table1)

    paths = sub.add_parser(
        "trajectories",
        help="the built-in trajectories (and CSV paths of one's own, checked) with a picture",
    )
    paths.add_argument("files", nargs="*", help="CSV files t,x,y,z,roll,pitch,yaw to check")
    paths.add_argument("--out", default="results/trajectories")
    paths.set_defaults(func=cmd_trajectories)

    bench = sub.add_parser("bench", help="planning-step benchmark (prints figures, ratios)")
    bench.add_argument("--json", help="also write the headline figures to this file")
    bench.add_argument("--repeats", type=int, default=300, help="timed repetitions")
    bench.set_defaults(func=cmd_bench)

    experiments = sub.add_parser(
        "bench-experiments",
        help="trial-steps per second in process and through a local stack (1, 2 workers)",
    )
    experiments.add_argument("--json", help="also write the figures to this file")
    experiments.add_argument("--repeats", type=int, default=3, help="medians of this many")
    experiments.add_argument("--n-points", type=int, default=500, help="trajectory points")
    experiments.add_argument(
        "--table1-trials",
        type=int,
        metavar="N",
        help="instead: the whole Table I at N trials over REST (POST /experiments on a local "
        "stack) beside the same in process; wall times, rows checked equal",
    )
    experiments.set_defaults(func=cmd_bench_experiments)

    scale = sub.add_parser(
        "bench-scale",
        help="an experiment over REST on 1, 2 and 4 simulated small hosts (root: network "
        "namespaces and CPU quotas); the scaling table and CPU shares",
    )
    scale.add_argument("--json", help="also write the figures to this file")
    scale.add_argument("--hosts", default="1,2,4", help="host counts, comma-separated")
    scale.add_argument("--backends", default="kinematic,mujoco", help="kinematic, mujoco")
    scale.add_argument("--cores", type=float, default=0.25, help="CPU quota of a host (cores)")
    scale.add_argument(
        "--delay-ms", type=float, default=0.5, help="link delay each way (ms; netem)"
    )
    scale.add_argument("--scale", type=float, default=1.0, help="multiplies the workloads' trials")
    scale.add_argument(
        "--lanes", type=int, default=25, help="lanes per batch (the workload is 8 batches)"
    )
    scale.add_argument(
        "--table1-trials",
        type=int,
        metavar="N",
        help="instead: Table I's whole grid at N trials under MuJoCo over REST on the last "
        "of --hosts, beside the same in process; wall times, rows checked equal",
    )
    scale.set_defaults(func=cmd_bench_scale)

    from cotransport.apps import estop
    from cotransport.numerics.prediction import add_subcommands

    estop.add_parser(sub)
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
