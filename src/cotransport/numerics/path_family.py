"""Seeded families of generated paths: evidence kept apart from the paths designs are tuned on.

Each path is a walk of the handle along a planar curve given by its curvature κ(s) over arc
length s, with the EE yaw along the curve's heading, a pace profile, and a height profile:

* ``eight``: figure-eights, loops of radius R turning one way then the other;
* ``spiral``: a curvature that grows or decays along the path (in- or outward spirals);
* ``wander``: random smooth curves, κ(s) a smoothed random process;
* ``stops``: a gentler wander walked with stops (1-2 s at rest) and reversals (walked
  backwards for 2-4 s, the handle's yaw kept, the person does not turn round).

The pace is drawn in [0.1, 0.6] m/s; every curvature is bounded by min(4 m⁻¹, 2 rad/s ÷
pace), so the yaw turns at most 2 rad/s (B's sharp turns reach 2.1) and a step moves at
most 0.06 m: within the
trajectory rules (trajectories.check_path) and the base's limits. The height changes by
smooth steps or a slow wave, within ±0.1 m of the carry pose, which the arm reaches with
the torso fixed. Roll and pitch stay at the carry pose's (the object is held level).

A family is drawn from one seed and nothing else: path i of the family of seed S is the
same on every machine, and a family is never redrawn after its results were looked at.
:data:`TUNING_SEED` gives the paths designs may be tuned on, :data:`HELDOUT_SEED` the ones
they are judged on.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from cotransport.checks import FloatArray
from cotransport.numerics.trajectories import DT_S, N_POINTS, PATH_COLUMNS, check_path

#: The seeds of the two families (fixed before any design was judged on them).
TUNING_SEED = 20271
HELDOUT_SEED = 90210
#: Paths of each family: the tuning family's, and the held-out family's.
TUNING_PATHS = 8
HELDOUT_PATHS = 24
KINDS = ("eight", "spiral", "wander", "stops")
#: The bounds every path keeps.
PACE_MPS = (0.1, 0.6)
MAX_CURVATURE_PER_M = 4.0
MAX_YAW_RATE_RADPS = 2.0
MAX_HEIGHT_M = 0.1
RAMP_S = 2.0


class GeneratedPath(NamedTuple):
    """One path of a family: its name, what it is, and its poses as offsets (T, 6)."""

    name: str
    kind: str
    pace_mps: float
    offsets: FloatArray  # (T, 6) [x, y, z, roll, pitch, yaw] from the first pose


def _smooth_step(x: FloatArray) -> FloatArray:
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, 1.0)))


def _smoothed_noise(rng: np.random.Generator, n: int, width: int) -> FloatArray:
    """Gaussian noise smoothed by a Hann window of ``width`` samples, scaled to peak 1."""
    window = np.hanning(width)
    raw = np.convolve(rng.normal(size=n + width), window / window.sum(), mode="same")[:n]
    return raw / max(float(np.abs(raw).max()), 1e-12)


def _curvature(kind: str, rng: np.random.Generator, s: FloatArray, kappa_max: float) -> FloatArray:
    """κ(s) (1/m) of a path of ``kind`` on the arc-length grid ``s`` (m)."""
    if kind == "eight":
        radius = rng.uniform(1.0 / kappa_max, min(2.0 / kappa_max, 1.0))
        loop = 2 * np.pi * radius  # one loop's length
        phase = (s / loop) % 2.0  # the first loop one way, the second the other
        sign = np.where(phase < 1.0, 1.0, -1.0) * rng.choice([-1.0, 1.0])
        blend = 0.15 * loop  # the change of direction takes this much path
        edge = np.minimum(phase % 1.0, 1.0 - phase % 1.0) * loop
        return sign * _smooth_step(edge / blend) / radius
    if kind == "spiral":
        tight = rng.uniform(0.5, 1.0) * kappa_max
        loose = rng.uniform(0.05, 0.3) * tight
        grow = np.clip(s / max(float(s[-1]), 1e-9), 0.0, 1.0)
        if rng.random() < 0.5:  # inward: tightening
            grow = 1.0 - grow
        return rng.choice([-1.0, 1.0]) * (tight + (loose - tight) * grow)
    share = 0.8 if kind == "wander" else 0.4
    meters = max(float(s[-1]), 1.0)
    width = max(int(len(s) * rng.uniform(0.6, 1.5) / meters), 3)  # about a metre
    return share * kappa_max * _smoothed_noise(rng, len(s), width)


def _pace(kind: str, rng: np.random.Generator, pace: float, t: FloatArray) -> FloatArray:
    """The signed walking speed (m/s) at times ``t``: a ramp from rest, then the pace; with
    ``stops``, stops and reversals at random times."""
    speed = pace * _smooth_step(t / RAMP_S)
    if kind != "stops":
        return speed
    factor = np.ones_like(t)
    events = int(rng.integers(2, 4))
    slot = (float(t[-1]) - 5.0) / events  # one event in each slot, so they never overlap
    for k in range(events):
        start = 5.0 + k * slot + rng.uniform(0.0, slot - 6.5)
        if rng.random() < 0.5:  # a stop
            hold, level = rng.uniform(1.0, 2.0), 0.0
        else:  # walked backwards
            hold, level = rng.uniform(2.0, 4.0), -rng.uniform(0.3, 0.7)
        change = 1.0
        into = _smooth_step((t - start) / change)
        out = _smooth_step((t - start - change - hold) / change)
        factor += (level - 1.0) * (into - out)
    return speed * factor


def _height(rng: np.random.Generator, t: FloatArray) -> FloatArray:
    """Height offsets (m): smooth steps, or a slow wave, within ±MAX_HEIGHT_M."""
    if rng.random() < 0.5:
        z = np.zeros_like(t)
        for start in rng.uniform(3.0, float(t[-1]) - 4.0, size=int(rng.integers(1, 4))):
            z += rng.uniform(-0.08, 0.08) * _smooth_step((t - start) / rng.uniform(1.5, 3.0))
    else:
        period = rng.uniform(10.0, 25.0)
        z = rng.uniform(0.02, 0.08) * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
        z -= z[0]
    return np.clip(z, -MAX_HEIGHT_M, MAX_HEIGHT_M)


def generate(kind: str, rng: np.random.Generator, n_points: int = N_POINTS) -> GeneratedPath:
    """One path of ``kind`` drawn from ``rng`` (its name left empty)."""
    t = np.arange(n_points) * DT_S
    pace = float(rng.uniform(*PACE_MPS))
    kappa_max = min(MAX_CURVATURE_PER_M, MAX_YAW_RATE_RADPS / pace)
    velocity = _pace(kind, rng, pace, t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (velocity[1:] + velocity[:-1]) * DT_S)])
    # the curve on a fine grid covering every arc length the walk reaches
    fine = np.linspace(min(float(s.min()), 0.0), max(float(s.max()), 1e-6), 20 * n_points)
    kappa = np.clip(_curvature(kind, rng, fine - fine[0], kappa_max), -kappa_max, kappa_max)
    heading = _integral(kappa, fine)  # from 0: walked off the way the robot faces
    x, y = _integral(np.cos(heading), fine), _integral(np.sin(heading), fine)
    offsets = np.zeros((n_points, 6))
    offsets[:, 0] = np.interp(s, fine, x)
    offsets[:, 1] = np.interp(s, fine, y)
    offsets[:, 2] = _height(rng, t)
    offsets[:, 5] = np.interp(s, fine, heading)
    return GeneratedPath("", kind, pace, offsets - offsets[0])


def _integral(f: FloatArray, s: FloatArray) -> FloatArray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(s))])


def family(seed: int, count: int, prefix: str, n_points: int = N_POINTS) -> list[GeneratedPath]:
    """``count`` paths drawn from ``seed`` alone, the kinds in turn, named ``prefix-00``...

    Every path passes :func:`~cotransport.numerics.trajectories.check_path`."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    paths = []
    for i in range(count):
        path = generate(KINDS[i % len(KINDS)], rng, n_points)
        check_path(path.offsets)
        paths.append(path._replace(name=f"{prefix}-{i:02d}"))
    return paths


def tuning_family() -> list[GeneratedPath]:
    """The paths designs may be tuned on."""
    return family(TUNING_SEED, TUNING_PATHS, "tuning")


def heldout_family() -> list[GeneratedPath]:
    """The paths designs are judged on, never tuned on."""
    return family(HELDOUT_SEED, HELDOUT_PATHS, "heldout")


def write_csv(path: Path, offsets: FloatArray) -> Path:
    """A path as the trajectory CSV (``t,x,y,z,roll,pitch,yaw``) ``read_path_csv`` reads."""
    lines = [",".join(PATH_COLUMNS)]
    for i, row in enumerate(offsets):
        lines.append(f"{i * DT_S:.1f}," + ",".join(f"{v:.9f}" for v in row))
    path.write_text("\n".join(lines) + "\n")
    return path
