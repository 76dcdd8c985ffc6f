"""The built-in reference trajectories: 500 EE poses at τ = 0.1 s.

All are paths of the carried object's robot-side handle, starting at the robot's EE pose so
that e(0) = 0 before disturbance:

* the path heading ψ(s) is given as a function of arc length s, and the planar path is its
  integral (x, y) = ∫(cos ψ, sin ψ) ds, so the EE yaw can follow the walking direction;
* the walking speed ramps up over the first seconds (the team starts at rest);
* roll and pitch keep their start values (the object is held level; D has no
  orientation part, paper eq. 1).

Two shapes:

* the slalom: ψ(s) = 0.6 sin(2πs / 4 m), EE height ±5 cm over 25 s;
* the meander: six turns (±90°, ±60°) each completed within 0.3 m of path, and two 8 cm
  height changes within 1.5 s: sharp turns a predictor cannot anticipate.

``A`` and ``B`` are the paper's trajectories as reconstructed from what it states (500
points at τ; B "more complex" than A, "with sharp turns"; paths in x, y and z) with the one
thing it leaves open, the pace, fitted on the PO-HU column of Table I alone
(``scripts/reconstruct_paths.py``; docs/results.md, "Reconstructing A and B"): A is the
slalom at 0.6 m/s (the same curve, walked further), B the meander at 0.25 m/s (the same
turns at the same times, so further apart along a longer path). ``slalom`` and ``meander``
are both at SPEED_MPS, the project's A and B until 2026-12-16, kept so that earlier results
stay reproducible.

The base's limits hold: at most 0.6 m/s (1.0 m/s) and 2.1 rad/s of yaw in B's corners
(4.5 rad/s). At A's pace the arm's rate caps bind for about a second where its elbow
straightens (tests/test_closed_loop.py: 12.6 cm at worst without disturbance, 1 cm RMS).
A walks 29 m, B 12 m, the slalom and the meander 8.8 m each.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from cotransport.checks import FloatArray, as_float_array
from cotransport.errors import ParameterError, UnknownNameError

N_POINTS = 500
DT_S = 0.1
RAMP_S = 2.0
#: The pace of the slalom and the meander as first defined (a slow carry).
SPEED_MPS = 0.18
#: The paces fitted on Table I's PO-HU column (scripts/reconstruct_paths.py).
PAPER_A_SPEED_MPS = 0.6
PAPER_B_SPEED_MPS = 0.25


@dataclass(frozen=True)
class Trajectory:
    """A reference: ``poses`` (T, 6) world EE poses at ``dt_s`` spacing."""

    name: str
    poses: FloatArray
    dt_s: float


def _arc_length(t: FloatArray, speed_mps: float) -> FloatArray:
    """s(t) walked at ``speed_mps`` after a smooth (raised-cosine) ramp from rest."""
    ramp = np.clip(t / RAMP_S, 0.0, 1.0)
    speed = speed_mps * 0.5 * (1.0 - np.cos(np.pi * ramp))
    return np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])


def _smooth_step(x: FloatArray) -> FloatArray:
    """0 for x <= 0, 1 for x >= 1, raised cosine in between."""
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, 1.0)))


def _from_heading(
    start: FloatArray,
    heading: Callable[[FloatArray], FloatArray],
    height: FloatArray,
    speed_mps: float,
) -> FloatArray:
    """Poses along the planar path of heading ψ(s), integrated on a fine arc-length grid."""
    t = np.arange(N_POINTS) * DT_S
    s = _arc_length(t, speed_mps)
    fine = np.linspace(0.0, s[-1], 20 * N_POINTS)
    psi_fine = heading(fine)
    x = _cumulative_trapezoid(np.cos(psi_fine), fine)
    y = _cumulative_trapezoid(np.sin(psi_fine), fine)
    poses = np.tile(start, (N_POINTS, 1))
    poses[:, 0] += np.interp(s, fine, x)
    poses[:, 1] += np.interp(s, fine, y)
    poses[:, 2] += height
    poses[:, 5] += heading(s)
    return poses


def _cumulative_trapezoid(f: FloatArray, s: FloatArray) -> FloatArray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(s))])


def slalom(start: FloatArray, speed_mps: float, name: str = "slalom") -> Trajectory:
    """The slalom walked at ``speed_mps`` from the EE pose ``start``."""
    start = as_float_array(start, "start", (6,))
    t = np.arange(N_POINTS) * DT_S
    height = 0.05 * np.sin(2 * np.pi * t / 25.0)
    poses = _from_heading(start, lambda s: 0.6 * np.sin(2 * np.pi * s / 4.0), height, speed_mps)
    return Trajectory(name, poses, DT_S)


_MEANDER_TURNS = (  # (arc length where the turn starts at SPEED_MPS, m; heading change, rad)
    (1.2, np.pi / 2),
    (2.3, -np.pi / 2),
    (3.5, -np.pi / 2),
    (4.6, np.pi / 2),
    (5.9, np.pi / 3),
    (7.0, -np.pi / 3),
)
_MEANDER_TURN_M = 0.3


def meander(start: FloatArray, speed_mps: float, name: str = "meander") -> Trajectory:
    """The meander walked at ``speed_mps`` from the EE pose ``start``. Its turns come at the
    same times at any pace (their arc lengths scale with it), each completed within the same
    0.3 m, so a faster walk turns faster."""
    start = as_float_array(start, "start", (6,))
    stretch = speed_mps / SPEED_MPS

    def heading(s: FloatArray) -> FloatArray:
        return sum(
            (
                angle * _smooth_step((s - s0 * stretch) / _MEANDER_TURN_M)
                for s0, angle in _MEANDER_TURNS
            ),
            np.zeros_like(s),
        )

    t = np.arange(N_POINTS) * DT_S
    height = 0.08 * (_smooth_step((t - 15.0) / 1.5) - _smooth_step((t - 35.0) / 1.5))
    return Trajectory(name, _from_heading(start, heading, height, speed_mps), DT_S)


def trajectory_a(start: FloatArray) -> Trajectory:
    """The paper's smooth trajectory A (reconstructed), from the EE pose ``start``."""
    return slalom(start, PAPER_A_SPEED_MPS, "A")


def trajectory_b(start: FloatArray) -> Trajectory:
    """The paper's sharp-turn trajectory B (reconstructed), from the EE pose ``start``."""
    return meander(start, PAPER_B_SPEED_MPS, "B")


def trajectory_slalom(start: FloatArray) -> Trajectory:
    """The gentle slalom at 0.18 m/s (the project's first A)."""
    return slalom(start, SPEED_MPS)


def trajectory_meander(start: FloatArray) -> Trajectory:
    """The meander of sharp turns at 0.18 m/s (the project's first B)."""
    return meander(start, SPEED_MPS)


class TrajectoryName(StrEnum):
    """The built-in reference trajectories."""

    A = "A"  # the paper's smooth trajectory, reconstructed
    B = "B"  # the paper's trajectory of sharp turns, reconstructed
    SLALOM = "slalom"  # A as first defined here, at SPEED_MPS
    MEANDER = "meander"  # B as first defined here, at SPEED_MPS


#: The paper's trajectories, the ones Table I sweeps.
PAPER_TRAJECTORIES = (TrajectoryName.A, TrajectoryName.B)
#: The paper's trajectory a built-in one stands in for in Table I's rows and marks: the
#: slalom and the meander were our A and B before the reconstruction.
PAPER_ROLE = {"A": "A", "B": "B", "slalom": "A", "meander": "B"}

TRAJECTORIES: dict[str, Callable[[FloatArray], Trajectory]] = {
    "A": trajectory_a,
    "B": trajectory_b,
    "slalom": trajectory_slalom,
    "meander": trajectory_meander,
}


#: A path of one's own: at most this many poses (5 minutes at τ), ...
MAX_PATH_POINTS = 3000
#: ... each within this of the one before: the base's 1 m/s, and its 4.5 rad/s of yaw,
#: over one period τ (the arm adds reach, not speed to count on).
MAX_STEP_M = 0.1
MAX_STEP_RAD = 0.45
PATH_COLUMNS = ("t", "x", "y", "z", "roll", "pitch", "yaw")


def check_path(
    rows: object,
    name: str = "path",
    max_step_m: float = MAX_STEP_M,
    max_step_rad: float = MAX_STEP_RAD,
    bound_by: str = "the base's 1 m/s",
) -> FloatArray:
    """A path of one's own as (T, 6) offsets [x, y, z, roll, pitch, yaw] from its first pose.

    Args:
        name: what the errors call it.
        max_step_m, max_step_rad: the largest step between rows, and ``bound_by``, what sets
            it (the robot's speed for a trajectory; a person's for a recorded human).

    Raises:
        ParameterError: not 2 to MAX_PATH_POINTS rows of 6 finite numbers, or a step the
            robot cannot follow (named by row, from 0, and column).
    """
    try:
        poses = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(name, "rows of 6 numbers", "rows of other lengths") from None
    if poses.ndim != 2 or poses.shape[1] != 6 or not 2 <= len(poses) <= MAX_PATH_POINTS:
        raise ParameterError(
            name, f"2 to {MAX_PATH_POINTS} rows of 6 numbers", f"shape {poses.shape}"
        )
    bad = np.argwhere(~np.isfinite(poses))
    if len(bad):
        row, col = bad[0]
        raise ParameterError(
            name, "finite numbers", f"{poses[row, col]} at row {row}, {PATH_COLUMNS[col + 1]}"
        )
    step = np.diff(poses, axis=0)
    moved = np.linalg.norm(step[:, :3], axis=1)
    turned = np.abs((step[:, 3:] + np.pi) % (2 * np.pi) - np.pi)
    if (far := np.flatnonzero(moved > max_step_m)).size:
        row = int(far[0]) + 1
        raise ParameterError(
            name,
            f"steps of at most {max_step_m:g} m ({bound_by} over τ = {DT_S} s)",
            f"{moved[row - 1]:.3f} m from row {row - 1} to row {row}",
        )
    if (wide := np.argwhere(turned > max_step_rad)).size:
        row, col = int(wide[0][0]) + 1, int(wide[0][1])
        raise ParameterError(
            name,
            f"angle steps of at most {max_step_rad:g} rad over τ = {DT_S} s",
            f"{turned[row - 1, col]:.3f} rad of {PATH_COLUMNS[col + 4]} "
            f"from row {row - 1} to row {row}",
        )
    return poses - poses[0]


def read_path_csv(path: str | Path) -> list[list[float]]:
    """A path from a CSV file with the header t,x,y,z,roll,pitch,yaw (s, m, rad), one row
    every τ from t = 0; returns its rows' poses (x..yaw).

    Raises:
        ParameterError: unreadable, another header, t not 0, τ, 2τ..., or (check_path) a
            path the robot cannot follow.
    """
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError("trajectory", "a readable UTF-8 CSV file", f"{path}: {exc}") from None
    header = [h.strip() for h in (lines[0].split(",") if lines else [])]
    if header != list(PATH_COLUMNS):
        raise ParameterError(
            "trajectory", f"a header {','.join(PATH_COLUMNS)}", f"{path}: {header}"
        )
    rows: list[list[float]] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        try:
            values = [float(c) for c in cells]
        except ValueError:
            raise ParameterError(
                "trajectory", "numbers", f"{path}, line {number}: {line!r}"
            ) from None
        if len(values) != len(PATH_COLUMNS):
            raise ParameterError(
                "trajectory",
                f"{len(PATH_COLUMNS)} columns",
                f"{path}, line {number}: {len(values)}",
            )
        expected_t = (len(rows)) * DT_S
        if not abs(values[0] - expected_t) <= 1e-6:
            raise ParameterError(
                "trajectory", f"one row every τ = {DT_S} s from t = 0",
                f"{path}, line {number}: t = {values[0]}, expected {expected_t:g}",
            )  # fmt: skip
        rows.append(values[1:])
    check_path(rows)
    return rows


def custom(start: FloatArray, offsets: FloatArray) -> Trajectory:
    """A path of one's own (``check_path`` offsets) from the EE pose ``start``."""
    return Trajectory("custom", as_float_array(start, "start", (6,)) + offsets, DT_S)


def trajectory(name: str, start: FloatArray) -> Trajectory:
    """Trajectory ``name`` (a TrajectoryName) from the EE pose ``start``."""
    try:
        make = TRAJECTORIES[name]
    except KeyError:
        raise UnknownNameError("trajectory", name, sorted(TRAJECTORIES)) from None
    return make(start)
