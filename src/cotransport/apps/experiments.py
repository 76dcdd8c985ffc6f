"""The paper's Table I as one reproducible sweep, in process, on every core.

What is swept is an :class:`~cotransport.spec.Experiment`: by default Table I's grid
(trajectories A, B × reference predicted (H = 3) and nominal (H = 8) × Q ∈ {1000·I₆,
500·I₆} × q ∈ {0.4, 0.7}) × the four algorithms × 100 trials, R = I₉, κ = 1, 12 candidates,
500 steps at τ = 0.1 s.

The unit of work is one chunk of trials of one (cell, algorithm): its trials advance
together, every planning step scoring all their candidates in one kernel call. Units run in
a process pool and are written to ``DIR/units/`` as they finish, so a killed sweep resumes
without redoing them; ``DIR/config.json`` pins the configuration and a resumed sweep with
another one is refused. Trial i draws from (seed, i) only: the same seed gives the same
numbers, and every algorithm meets the same humans.
"""

from __future__ import annotations

import json
import logging
import os
import time
import zipfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cotransport.apps.stats import outcome_summary
from cotransport.checks import positive_int
from cotransport.errors import ParameterError
from cotransport.numerics.backends import make_backend
from cotransport.numerics.closed_loop import ClosedLoopResult, run_closed_loop
from cotransport.numerics.dare import NU, CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import FetchKinematics, RobotKinematics
from cotransport.numerics.planning import Variant
from cotransport.spec import Cell, Experiment, HumanSource, Reference, RunSpec

log = logging.getLogger("cotransport.experiments")

#: The cell whose tracked paths are kept for Fig. 3 and per-step costs for Fig. 4.
FIGURE_CELL = {"Q": 1000.0, "q": 0.4}


@dataclass(frozen=True)
class Sweep:
    """An experiment as the in-process engine runs it; stored in ``config.json`` so that a
    resume with another configuration is refused.

    Attributes:
        experiment: What is computed.
        chunk: Trials per unit of work (a unit is written when it completes).
        lstm_weights: The LSTM weights file for the predicted cells; "" for the shipped one.
    """

    experiment: Experiment
    chunk: int = 25
    lstm_weights: str = ""

    def __post_init__(self) -> None:
        positive_int(self.chunk, "chunk")

    @property
    def run(self) -> RunSpec:
        return self.experiment.run

    @property
    def cells(self) -> list[Cell]:
        return self.experiment.cells()

    def cell(self, trajectory: str, reference: Reference, Q: float, q: float) -> Cell:
        """The cell of these grid values (the figures' cell, say)."""
        for cell in self.cells:
            s = cell.spec
            if (s.trajectory, s.reference, s.Q, s.q) == (trajectory, reference, Q, q):
                return cell
        raise KeyError((trajectory, reference, Q, q))

    def figure_cell(self) -> Cell | None:
        """Fig. 4's cell: A_N (or the cell standing in for it) at FIGURE_CELL's weights, as
        the paper's; in a sweep without it, the first nominal cell at those weights, then the
        first cell; None if no cell has them."""
        at = [c for c in self.cells if (c.spec.Q, c.spec.q) == tuple(FIGURE_CELL.values())]
        at.sort(key=lambda c: (c.paper_name != "A_N", c.spec.reference is not Reference.NOMINAL))
        return at[0] if at else None

    def to_json(self) -> dict[str, Any]:
        return {
            "experiment": self.experiment.model_dump(mode="json"),
            "chunk": self.chunk,
            "lstm_weights": self.lstm_weights,
        }

    def chunks(self) -> list[range]:
        trials, step = self.run.trials, min(self.chunk, self.run.trials)
        return [range(i, min(i + step, trials)) for i in range(0, trials, step)]

    def unit_count(self) -> int:
        """How many units the sweep has, counted without making its cells."""
        return self.experiment.cell_count() * len(self.run.algorithms) * len(self.chunks())

    def units(self) -> Iterator[tuple[Cell, Variant, range]]:
        for cell in self.cells:
            for algorithm in self.run.algorithms:
                for trials in self.chunks():
                    yield cell, algorithm, trials


def unit_name(cell: Cell, algorithm: str, trials: range) -> str:
    return f"{cell.key}_{algorithm}_{trials.start:04d}-{trials.stop:04d}"


# ---------------------------------------------------------------------- trials in process

_KINEMATICS: FetchKinematics | None = None


def _kinematics() -> FetchKinematics:
    global _KINEMATICS  # one model per worker process
    if _KINEMATICS is None:
        _KINEMATICS = FetchKinematics()
    return _KINEMATICS


def robot_weights(spec: RunSpec, kinematics: RobotKinematics) -> CostWeights | None:
    """The run's weights for a robot whose u is not the Fetch's size (None: the run's own):
    R = c·I_m for the run's scale c; a full R of the run's is the Fetch's size, refused."""
    n = kinematics.n_input
    if n == NU:
        return None
    if isinstance(spec.R, list):
        raise ParameterError("R", f"a scale for {kinematics.robot.name} (its u has {n} entries)")
    w = spec.weights()
    return CostWeights(Q=w.Q, R=spec.R * np.eye(n), Sigma=w.Sigma, kappa=w.kappa, n_input=n)


def run_trials(
    spec: RunSpec,
    variant: Variant,
    trials: Sequence[int],
    lstm_weights: str = "",
    kinematics: RobotKinematics | None = None,
) -> ClosedLoopResult:
    """The given trials of one of ``spec``'s algorithms, in this process, in one batch."""
    kin = kinematics or _kinematics()
    if spec.human is HumanSource.TRACKED:
        raise ParameterError(
            "human", "a simulated or recorded human in process (a tracked one needs the "
            "services: the sim's or the Fetch bridge's tracker)", "tracked",
        )  # fmt: skip
    planner = spec.planner_config(variant, robot_weights(spec, kin))
    r_tilde = spec.nominal(kin)
    rnd = trial_randomness(
        spec.seed, trials, spec.human_sigma(), len(r_tilde), spec.candidates, kin.n_theta
    )
    recorded = spec.human is HumanSource.RECORDED
    human = np.stack([spec.human_path(i, kin) for i in trials]) if recorded else None
    actuators = spec.actuator_model()
    return run_closed_loop(
        kin,
        planner,
        r_tilde,
        kin.carry_posture,
        rnd,
        horizon_source=spec.horizon_source(kin, lstm_weights),
        backend=make_backend(spec.backend, kin, planner.dt_s, actuators),
        actuators=actuators,
        compensate=spec.compensation,
        human=human,
    )


#: What :func:`unit_arrays` writes into every unit file (the figures' cell's hold more).
UNIT_ARRAYS = frozenset(
    {"trials", "cost_total", "cost_total_executed", "tracking", "input", "input_executed",
     "pose", "joint_limit_fraction", "ee_error_max", "saturated_fraction", "seconds"}
)  # fmt: skip


def unit_arrays(
    cell: Cell,
    result: ClosedLoopResult,
    rows: NDArray[np.intp] | slice,
    trials: range,
    seconds: float,
) -> dict[str, Any]:
    """What a unit file holds, from the rows of a result that are its trials (in process,
    the whole result; through the services, some lanes of a batch). The tracked paths and
    per-step costs are kept for the figures' cell only."""
    at_limit = _kinematics().limits.at_position_limit(result.thetas[rows])
    out: dict[str, Any] = {
        "trials": np.arange(trials.start, trials.stop),
        "cost_total": result.cost_total[rows],
        "cost_total_executed": result.cost_total_executed[rows],
        "tracking": result.tracking_cost[rows],
        "input": result.input_cost[rows],
        "input_executed": result.executed_input_cost[rows],
        "pose": result.pose_cost[rows],
        "joint_limit_fraction": at_limit.mean(axis=1),
        "ee_error_max": result.ee_error_max[rows],
        "saturated_fraction": result.saturated_fraction[rows],
        "seconds": np.array(seconds),
    }
    if FIGURE_CELL["Q"] == cell.spec.Q and cell.spec.q == FIGURE_CELL["q"]:
        out["ee_positions"] = result.ee_poses[rows][..., :3].astype(np.float32)
        out["step_cost"] = result.step_cost[rows]
    return out


def run_unit(sweep: Sweep, cell: Cell, algorithm: Variant, trials: range) -> dict[str, Any]:
    """The trials of one chunk, in this process."""
    started = time.perf_counter()
    result = run_trials(cell.spec, algorithm, trials, sweep.lstm_weights)
    return unit_arrays(cell, result, slice(None), trials, time.perf_counter() - started)


def _run_and_store(sweep: Sweep, cell: Cell, algorithm: Variant, trials: range, path: Path) -> str:
    write_unit(path, run_unit(sweep, cell, algorithm, trials))
    return path.name


# ---------------------------------------------------------------------- unit files

#: The suffix of a unit file being written (np.savez appends ".npz" to a name without it,
#: so it is given an open file instead).
PARTIAL = ".tmp"


def write_unit(path: Path, arrays: dict[str, Any]) -> None:
    """Write a unit file that exists only when complete, whenever the writer is killed:
    into ``<name>.tmp``, flushed to disk, then renamed over ``path``."""
    partial = path.with_name(path.name + PARTIAL)
    with partial.open("wb") as stream:
        np.savez(stream, **arrays)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(partial, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # the rename too
    finally:
        os.close(directory)


def load_unit(path: Path) -> dict[str, Any] | None:
    """The arrays of a unit file; None if there is none or it cannot be read whole (cut
    short, corrupt, or of an older layout): then it is computed again."""
    try:
        with np.load(path) as stored:
            arrays = {name: stored[name] for name in stored.files}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        log.warning("%s is unreadable (%s): it is computed again", path, exc)
        return None
    missing = UNIT_ARRAYS - arrays.keys()
    if missing:
        log.warning("%s lacks %s: it is computed again", path, ", ".join(sorted(missing)))
        return None
    return arrays


def unit_done(path: Path) -> bool:
    """Whether ``path`` holds a complete unit; an unreadable one is removed."""
    if load_unit(path) is not None:
        return True
    path.unlink(missing_ok=True)
    return False


# ---------------------------------------------------------------------- the sweep


def prepare(out: Path, sweep: Sweep) -> Path:
    """Check the weights, the output directory and the configuration before any work."""
    predicted = [c for c in sweep.cells if c.spec.reference is Reference.PREDICTED]
    if predicted:  # a missing or corrupt weights file fails now
        predicted[0].spec.horizon_source(_kinematics(), sweep.lstm_weights)
    units = out / "units"
    try:
        units.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ParameterError("--out", "a directory that can be written", f"{out} ({exc})") from None
    for partial in [*units.glob(f"*{PARTIAL}"), *units.glob(f"*{PARTIAL}.npz")]:
        partial.unlink()  # a writer killed mid-file (".tmp.npz": an older release's)
    stored = out / "config.json"
    if stored.exists():
        previous = json.loads(stored.read_text())
        if previous != sweep.to_json():
            raise ParameterError(
                "--out",
                "an empty directory or one holding a sweep of the same configuration",
                f"{out} holds {previous}",
            )
    else:
        stored.write_text(json.dumps(sweep.to_json(), indent=2))
    return units


def run_sweep(
    out: Path,
    sweep: Sweep,
    jobs: int | None = None,
    progress: Callable[[str], None] = print,
) -> dict[str, dict[str, Any]]:
    """Run (or resume) every unit; returns the loaded unit results by name."""
    units_dir = prepare(out, sweep)
    todo = [
        (cell, alg, trials, units_dir / f"{unit_name(cell, alg, trials)}.npz")
        for cell, alg, trials in sweep.units()
    ]
    pending = [u for u in todo if not unit_done(u[3])]
    done = len(todo) - len(pending)
    if done:
        progress(f"resuming: {done} of {len(todo)} units already done")
    started = time.perf_counter()
    jobs = jobs or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        queue = iter(pending)  # submitted lazily, two per worker in flight
        futures = {pool.submit(_run_and_store, sweep, *u) for u in islice(queue, 2 * jobs)}
        finished = 0
        while futures:
            ready, futures = wait(futures, return_when=FIRST_COMPLETED)
            for future in ready:
                name = future.result()
                finished += 1
                elapsed = time.perf_counter() - started
                eta = elapsed / finished * (len(pending) - finished)
                progress(
                    f"[{done + finished}/{len(todo)}] {name}  "
                    f"{elapsed:.0f} s elapsed, ~{eta:.0f} s left"
                )
                futures |= {pool.submit(_run_and_store, sweep, *u) for u in islice(queue, 1)}
    return load_units([path for *_, path in todo])


def load_units(paths: Sequence[Path]) -> dict[str, dict[str, Any]]:
    """The arrays of the given unit files, by name.

    Raises:
        ParameterError: one of them is missing or unreadable.
    """
    units = {}
    for path in paths:
        arrays = load_unit(path)
        if arrays is None:
            raise ParameterError("units", "every unit file, readable", path)
        units[path.stem] = arrays
    return units


#: The two accountings of C_total (numerics.closed_loop) and their unit arrays; the paper's
#: first.
ACCOUNTINGS = {"paper": "cost_total", "executed": "cost_total_executed"}


def summarize(sweep: Sweep, units: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Table I rows: one per (cell, algorithm, accounting), the paper's accounting first:
    C_total's mean, std, ci95, n, median, p95 and max, and the entry's failures (apps.stats:
    the shares of trials whose EE error exceeded 10 and 20 cm, of steps at a speed cap or a
    position limit)."""
    rows = []
    for cell in sweep.cells:
        for algorithm in sweep.run.algorithms:
            parts = [units[unit_name(cell, algorithm, t)] for t in sweep.chunks()]

            def joined(key: str, parts: list[dict[str, Any]] = parts) -> np.ndarray:
                return np.concatenate([p[key] for p in parts])

            alike = {
                "traj": cell.name,
                "Q": cell.spec.Q,
                "q": cell.spec.q,
                "algorithm": algorithm.value,
                "design": cell.spec.design_name,
                "joint_limit_fraction": float(joined("joint_limit_fraction").mean()),
                "pose_cost": float(joined("pose").mean()),
            }
            for accounting, key in ACCOUNTINGS.items():
                out = outcome_summary(
                    joined(key), joined("ee_error_max"), joined("saturated_fraction")
                )
                rows.append(
                    {
                        **alike,
                        "accounting": accounting,
                        **{k: out._asdict()[k] for k in ("mean", "std", "ci95", "n")},
                        "median": out.median,
                        "p95": out.p95,
                        "max": out.max,
                        "over_10cm": out.over_10cm,
                        "over_20cm": out.over_20cm,
                        "saturated_fraction": out.saturated,
                    }
                )
    return rows
