"""Evaluation of the LSTM predictor beside a constant-velocity extrapolation."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from cotransport.checks import FloatArray, positive_int
from cotransport.extras import requires_extra
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.disturbance import realized_reference, sample_disturbance
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.prediction.defaults import DEFAULT_WEIGHTS, EVAL_TRIALS, EVAL_WALKS
from cotransport.numerics.prediction.predictor import (
    ConstantVelocity,
    LstmPredictor,
    sliding_histories,
)
from cotransport.numerics.prediction.synthetic import HELD_OUT_STREAM, Walks, synthetic_walks
from cotransport.numerics.trajectories import trajectory

with requires_extra("predictor", "LSTM predictor"):
    import torch

HORIZONS = (3, 8)
TRAJECTORY_QS = (0.4, 0.7)
#: Velocity windows (steps) the baseline may use; the best on the held-out synthetic walks
#: is kept for each H, then applied unchanged to trajectories A and B.
VELOCITY_STEPS = (1, 2, 3, 5, 10, 15, 20)
DEFAULT_WALKS = EVAL_WALKS
DEFAULT_TRIALS = EVAL_TRIALS
#: Trajectory-set seeds are spawned under this key, apart from the synthetic streams.
_TRAJECTORY_STREAM = 3


def position_rmse(predicted: FloatArray, actual: FloatArray) -> float:
    """RMS of the 3-D position error (m) over every sample and step; (..., 6) each."""
    return float(np.sqrt(np.mean(np.sum((predicted[..., :3] - actual[..., :3]) ** 2, -1))))


class Predictions(NamedTuple):
    """Predictions of r(t..t+max H) at every step t of a set of walks that has max H
    steps after it, and the realized future."""

    actual: FloatArray  # (n, max H + 1, 6) r(t..t+max H)
    lstm: FloatArray  # (n, max H + 1, 6)
    const_velocity: dict[int, FloatArray]  # velocity steps -> (n, max H + 1, 6)
    conditional_mean: FloatArray  # r(t) + r̃(t+k) − r̃(t): the best any predictor can do


def predictions(predictor: LstmPredictor, walks: Walks) -> Predictions:
    """Every prediction of ``walks`` by the LSTM and by each constant-velocity window."""
    h_max = predictor.horizon_steps
    nominal, realized = walks.nominal, walks.realized
    steps = np.arange(realized.shape[1] - h_max)
    window = max(predictor.window, max(VELOCITY_STEPS) + 1)
    history = sliding_histories(realized, window, steps)
    ahead = steps[:, None] + np.arange(h_max + 1)
    lstm = np.concatenate(
        [
            predictor.predict_from_history(history[i : i + 8192, -predictor.window :])
            for i in range(0, len(history), 8192)
        ]
    )
    return Predictions(
        actual=realized[:, ahead].reshape(-1, h_max + 1, 6),
        lstm=lstm,
        const_velocity={
            n: ConstantVelocity(h_max, n).predict_from_history(history) for n in VELOCITY_STEPS
        },
        conditional_mean=(
            realized[:, steps, None] + nominal[:, ahead] - nominal[:, steps, None]
        ).reshape(-1, h_max + 1, 6),
    )


def rmse_table(p: Predictions, horizon: int, velocity_steps: int) -> dict[str, float]:
    """RMSE (m) over steps 1..horizon of each predictor."""
    k = slice(1, horizon + 1)
    table = {
        "lstm": position_rmse(p.lstm[:, k], p.actual[:, k]),
        "const_velocity": position_rmse(p.const_velocity[velocity_steps][:, k], p.actual[:, k]),
        "conditional_mean": position_rmse(p.conditional_mean[:, k], p.actual[:, k]),
    }
    # The future disturbance increments are independent of anything observed, so a
    # predictor's mean squared error is the floor's plus its own squared excess.
    floor = table["conditional_mean"]
    for name in ("lstm", "const_velocity"):
        table[f"{name}_excess"] = float(np.sqrt(max(table[name] ** 2 - floor**2, 0.0)))
    return table


def best_velocity_steps(p: Predictions, horizon: int) -> int:
    """The constant-velocity window with the lowest RMSE over steps 1..horizon."""
    k = slice(1, horizon + 1)
    return min(
        p.const_velocity, key=lambda n: position_rmse(p.const_velocity[n][:, k], p.actual[:, k])
    )


def trajectory_walks(name: str, q: float, seed: int, n_trials: int) -> Walks:
    """``n_trials`` disturbance realizations of trajectory ``name`` at strength ``q``, from
    the EE pose of the carry posture (as the experiments start)."""
    start = FetchKinematics().ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    poses = trajectory(name, start).poses
    key = (_TRAJECTORY_STREAM, ord(name), round(q * 1000))
    disturbance = np.stack(
        [
            sample_disturbance(
                np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(*key, i))),
                sigma_from_q(q),
                len(poses),
            )
            for i in range(n_trials)
        ]
    )
    nominal = np.broadcast_to(poses, (n_trials, *poses.shape))
    return Walks(nominal, realized_reference(poses, disturbance), np.full(n_trials, q))


def inference_latency_us(predictor: LstmPredictor, trials: int, repeats: int = 500) -> float:
    """Median wall time (µs) of one :meth:`LstmPredictor.horizon` call for ``trials``
    trials at step 200, on one torch thread."""
    observed = np.repeat(synthetic_walks(0, 1, 201, HELD_OUT_STREAM).realized, trials, axis=0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(50):
            predictor.horizon(200, observed)
        times = np.empty(repeats)
        for i in range(repeats):
            started = time.perf_counter()
            predictor.horizon(200, observed)
            times[i] = time.perf_counter() - started
    finally:
        torch.set_num_threads(threads)
    return float(np.median(times) * 1e6)


def _merge(parts: list[Walks]) -> Walks:
    return Walks(*(np.concatenate(field) for field in zip(*parts, strict=True)))


def evaluate(
    weights: Path = DEFAULT_WEIGHTS,
    seed: int = 0,
    json_path: Path | None = None,
    *,
    n_walks: int = DEFAULT_WALKS,
    n_trials: int = DEFAULT_TRIALS,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Position RMSE of the LSTM and of the constant-velocity baseline, and latency.

    Data: ``n_walks`` held-out synthetic walks of 400 steps (q ∈ [0, 0.8]), and
    ``n_trials`` disturbance realizations of trajectories A and B at q = 0.4 and 0.7 each.
    Every step with 8 steps after it is predicted; the RMSE (m) is over the 3-D position
    error at steps 1..H of each prediction, against the realized future r. The baseline's
    velocity window is the best for each H on the synthetic walks. The conditional mean
    r(t) + r̃(t+k) − r̃(t) is the floor no predictor can beat: the realized future holds the
    disturbance increments, which nothing observed can tell.

    Args:
        weights: Weights file.
        seed: Seeds the held-out walks and the disturbances (integer >= 0).
        json_path: Where to write the figures, if given: ``lstm_rmse`` and
            ``const_velocity_rmse`` for H = 3, A and B pooled (m), ``inference_us`` the
            median latency of one call for one trial, and the full tables.
        n_walks: Held-out synthetic walks.
        n_trials: Disturbance realizations per trajectory and q.
        log: Where the table goes.

    Returns:
        The figures written to ``json_path``.
    """
    seed = positive_int(seed, "seed", minimum=0)
    n_walks = positive_int(n_walks, "n_walks")
    n_trials = positive_int(n_trials, "n_trials")
    predictor = LstmPredictor(max(HORIZONS), weights)
    walks = {"synthetic": synthetic_walks(seed, n_walks, 400, HELD_OUT_STREAM)}
    for name in ("A", "B"):
        for q in TRAJECTORY_QS:
            walks[f"{name} q={q:g}"] = trajectory_walks(name, q, seed, n_trials)
    walks["A+B"] = _merge([w for key, w in walks.items() if key != "synthetic"])
    sets = {key: predictions(predictor, w) for key, w in walks.items()}
    velocity_steps = {h: best_velocity_steps(sets["synthetic"], h) for h in HORIZONS}
    table = {
        key: {f"H{h}": rmse_table(p, h, velocity_steps[h]) for h in HORIZONS}
        for key, p in sets.items()
    }
    latency = {n: inference_latency_us(predictor, n) for n in (1, 100)}
    log(f"position RMSE (m) over the horizon against the realized future; {weights}")
    log(
        f"{'data':12s} {'H':>2s} {'LSTM':>8s} {'const-v':>8s} {'ratio':>6s} {'floor':>8s}"
        f" {'LSTM excess':>12s} {'const-v excess':>15s}"
    )
    for key, row in table.items():
        for h in HORIZONS:
            r = row[f"H{h}"]
            log(
                f"{key:12s} {h:2d} {r['lstm']:8.4f} {r['const_velocity']:8.4f} "
                f"{r['lstm'] / r['const_velocity']:6.3f} {r['conditional_mean']:8.4f} "
                f"{r['lstm_excess']:12.4f} {r['const_velocity_excess']:15.4f}"
            )
    log(
        "const-v: velocity over the last "
        + ", ".join(f"{n} steps for H = {h}" for h, n in velocity_steps.items())
        + " (the best on the synthetic walks); floor: the conditional mean; excess: "
        "sqrt(RMSE² − floor²), the part a predictor can reduce"
    )
    log(
        f"inference: median {latency[1]:.0f} µs per call for 1 trial, {latency[100]:.0f} µs "
        "for 100 trials batched (one torch thread)"
    )
    result: dict[str, Any] = {
        "lstm_rmse": table["A+B"]["H3"]["lstm"],
        "const_velocity_rmse": table["A+B"]["H3"]["const_velocity"],
        "inference_us": latency[1],
        "inference_us_100_trials": latency[100],
        "const_velocity_steps": {f"H{h}": n for h, n in velocity_steps.items()},
        "rmse_m": table,
        "weights": str(weights),
        "seed": seed,
        "n_walks": n_walks,
        "n_trials": n_trials,
    }
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
        log(f"wrote {json_path}")
    return result
