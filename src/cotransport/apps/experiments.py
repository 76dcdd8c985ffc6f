"""The paper's Table I as one reproducible sweep, in process, on every core.

Grid: trajectories A, B × reference P (LSTM-predicted r̃, H = 3) and N (nominal r̃, H = 8) ×
Q ∈ {1000·I₆, 500·I₆} × q ∈ {0.4, 0.7} × the four algorithms × trials; R = I₉, κ = 1,
12 candidates, 500 steps at τ = 0.1 s.

The unit of work is one chunk of trials of one (cell, algorithm): its trials advance
together, every planning step scoring all their candidates in one kernel call. Units run in
a process pool and are written to ``DIR/units/`` as they finish, so a killed sweep resumes
without redoing them; ``DIR/config.json`` pins the configuration and a resumed sweep with
another one is refused. Trial i draws from (seed, i) only: the same seed gives the same
numbers, and every algorithm meets the same humans.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.checks import positive_int
from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics.backends import BACKENDS, make_backend
from cotransport.numerics.closed_loop import HorizonSource, run_closed_loop
from cotransport.numerics.dare import SIGMA_CONVENTIONS, CostWeights
from cotransport.numerics.human import trial_randomness
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import PlannerConfig, Variant
from cotransport.numerics.trajectories import trajectory

TRAJECTORIES = ("A", "B")
REFERENCES = {"P": 3, "N": 8}  # reference mode -> horizon H (paper)
Q_SCALES = (1000.0, 500.0)
QS = (0.4, 0.7)
ALGORITHMS = tuple(v.value for v in Variant)
#: Cells whose tracked paths are kept for Fig. 3 and per-step costs for Fig. 4.
FIGURE_CELL = {"Q": 1000.0, "q": 0.4}


@dataclass(frozen=True)
class Cell:
    """One row of Table I."""

    traj: str  # "A" or "B"
    reference: str  # "P" or "N"
    Q: float
    q: float

    @property
    def name(self) -> str:
        return f"{self.traj}_{self.reference}"

    @property
    def horizon(self) -> int:
        return REFERENCES[self.reference]

    @property
    def key(self) -> str:
        return f"{self.name}_Q{self.Q:g}_q{self.q:g}"


@dataclass(frozen=True)
class SweepConfig:
    """What a sweep computes; stored in ``config.json`` to refuse a mismatched resume."""

    trials: int = 100
    seed: int = 0
    backend: str = "kinematic"
    sigma: str = "std"
    radius_rad: float = 0.05
    sampling: str = "random"
    chunk: int = 25
    weights: str = ""  # LSTM weights file for the P cells; "" = the shipped one
    trajectories: tuple[str, ...] = TRAJECTORIES
    references: tuple[str, ...] = tuple(REFERENCES)
    algorithms: tuple[str, ...] = ALGORITHMS
    cells: tuple[Cell, ...] = field(init=False)

    def __post_init__(self) -> None:
        positive_int(self.trials, "trials")
        positive_int(self.chunk, "chunk")
        if self.backend not in BACKENDS:
            raise UnknownNameError("backend", self.backend, list(BACKENDS))
        if self.sigma not in SIGMA_CONVENTIONS:
            raise UnknownNameError("sigma", self.sigma, list(SIGMA_CONVENTIONS))
        for name in self.trajectories:
            if name not in TRAJECTORIES:
                raise UnknownNameError("trajectory", name, list(TRAJECTORIES))
        for name in self.references:
            if name not in REFERENCES:
                raise UnknownNameError("reference", name, list(REFERENCES))
        for name in self.algorithms:
            Variant.parse(name)
        cells = tuple(
            Cell(t, r, Q, q)
            for t in self.trajectories
            for r in self.references
            for Q in Q_SCALES
            for q in QS
        )
        object.__setattr__(self, "cells", cells)

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("cells")
        data["trajectories"] = list(self.trajectories)
        data["references"] = list(self.references)
        data["algorithms"] = list(self.algorithms)
        return data

    def chunks(self) -> list[range]:
        return [
            range(i, min(i + self.chunk, self.trials)) for i in range(0, self.trials, self.chunk)
        ]

    def units(self) -> Iterator[tuple[Cell, str, range]]:
        for cell in self.cells:
            for algorithm in self.algorithms:
                for trials in self.chunks():
                    yield cell, algorithm, trials


def unit_name(cell: Cell, algorithm: str, trials: range) -> str:
    return f"{cell.key}_{algorithm}_{trials.start:04d}-{trials.stop:04d}"


# ---------------------------------------------------------------------- one unit (in a worker)

_KINEMATICS: FetchKinematics | None = None


def _kinematics() -> FetchKinematics:
    global _KINEMATICS  # one model per worker process
    if _KINEMATICS is None:
        _KINEMATICS = FetchKinematics()
    return _KINEMATICS


def horizon_source(reference: str, horizon: int, weights: str) -> HorizonSource | None:
    """None (nominal, the engine's default) or the LSTM predictor."""
    if reference == "N":
        return None
    from cotransport.numerics.prediction import DEFAULT_WEIGHTS, LstmPredictor

    return LstmPredictor(horizon=horizon, weights=Path(weights) if weights else DEFAULT_WEIGHTS)


def run_unit(config: SweepConfig, cell: Cell, algorithm: str, trials: range) -> dict[str, Any]:
    """The trials of one chunk; returns arrays to store (figures only for the figure cell)."""
    kin = _kinematics()
    theta0 = np.array(CARRY_POSTURE)
    r_tilde = trajectory(cell.traj, kin.ee_pose(np.zeros(2), theta0)).poses
    weights = CostWeights.paper(cell.Q, cell.q, sigma=config.sigma)
    planner = PlannerConfig(
        weights=weights,
        variant=Variant.parse(algorithm),
        horizon=cell.horizon,
        radius_rad=config.radius_rad,
        sampling=config.sampling,  # type: ignore[arg-type]
    )
    rnd = trial_randomness(config.seed, trials, weights.Sigma, len(r_tilde), planner.n_candidates)
    started = time.perf_counter()
    result = run_closed_loop(
        kin,
        planner,
        r_tilde,
        theta0,
        rnd,
        horizon_source=horizon_source(cell.reference, cell.horizon, config.weights),
        backend=make_backend(config.backend, kin, planner.dt_s),
    )
    limits = kin.limits
    bounded = np.isfinite(limits.theta_lower)
    at_limit = (
        np.isclose(result.thetas[..., bounded], limits.theta_lower[bounded], atol=1e-6)
        | np.isclose(result.thetas[..., bounded], limits.theta_upper[bounded], atol=1e-6)
    ).any(axis=-1)
    out: dict[str, Any] = {
        "trials": np.arange(trials.start, trials.stop),
        "cost_total": result.cost_total,
        "tracking": result.tracking_cost,
        "input": result.input_cost,
        "pose": result.pose_cost,
        "joint_limit_fraction": at_limit.mean(axis=1),
        "seconds": np.array(time.perf_counter() - started),
    }
    if FIGURE_CELL["Q"] == cell.Q and cell.q == FIGURE_CELL["q"]:
        out["ee_positions"] = result.ee_poses[..., :3].astype(np.float32)
        out["step_cost"] = result.step_cost
    return out


def _run_and_store(
    config: SweepConfig, cell: Cell, algorithm: str, trials: range, path: Path
) -> str:
    arrays = run_unit(config, cell, algorithm, trials)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # a unit file exists only when complete
    return path.name


# ---------------------------------------------------------------------- the sweep


def prepare(out: Path, config: SweepConfig) -> Path:
    """Check the weights, the output directory and the configuration before any work."""
    if "P" in config.references:  # a missing or corrupt weights file fails now
        horizon_source("P", REFERENCES["P"], config.weights)
    units = out / "units"
    try:
        units.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ParameterError("--out", "a directory that can be written", f"{out} ({exc})") from None
    stored = out / "config.json"
    if stored.exists():
        previous = json.loads(stored.read_text())
        if previous != config.to_json():
            raise ParameterError(
                "--out",
                "an empty directory or one holding a sweep of the same configuration",
                f"{out} holds {previous}",
            )
    else:
        stored.write_text(json.dumps(config.to_json(), indent=2))
    return units


def run_sweep(
    out: Path,
    config: SweepConfig,
    jobs: int | None = None,
    progress: Callable[[str], None] = print,
) -> dict[str, dict[str, Any]]:
    """Run (or resume) every unit; returns the loaded unit results by name."""
    units_dir = prepare(out, config)
    todo = [
        (cell, alg, trials, units_dir / f"{unit_name(cell, alg, trials)}.npz")
        for cell, alg, trials in config.units()
    ]
    pending = [u for u in todo if not u[3].exists()]
    done = len(todo) - len(pending)
    if done:
        progress(f"resuming: {done} of {len(todo)} units already done")
    started = time.perf_counter()
    jobs = jobs or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        queue = iter(pending)  # submitted lazily, two per worker in flight
        futures = {pool.submit(_run_and_store, config, *u) for u in islice(queue, 2 * jobs)}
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
                futures |= {pool.submit(_run_and_store, config, *u) for u in islice(queue, 1)}
    return {path.stem: dict(np.load(path)) for *_, path in todo}


def summarize(config: SweepConfig, units: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Table I rows: one per (cell, algorithm), mean, std, ci95 and n of C_total."""
    rows = []
    for cell in config.cells:
        for algorithm in config.algorithms:
            parts = [units[unit_name(cell, algorithm, t)] for t in config.chunks()]
            cost = np.concatenate([p["cost_total"] for p in parts])
            n = len(cost)
            std = float(cost.std(ddof=1)) if n > 1 else 0.0
            rows.append(
                {
                    "traj": cell.name,
                    "Q": cell.Q,
                    "q": cell.q,
                    "algorithm": algorithm,
                    "mean": float(cost.mean()),
                    "std": std,
                    "ci95": 1.96 * std / math.sqrt(n),
                    "n": n,
                    "median": float(np.median(cost)),
                    "joint_limit_fraction": float(
                        np.concatenate([p["joint_limit_fraction"] for p in parts]).mean()
                    ),
                    "pose_cost": float(np.concatenate([p["pose"] for p in parts]).mean()),
                }
            )
    return rows
