"""Seeded synthetic human walks: nominal handle paths r̃ and realized references r.

Each walk mimics the project's trajectories A and B (:mod:`cotransport.numerics.trajectories`): the
path heading ψ(s) is a function of arc length s and the planar path its integral, the
handle's yaw follows the heading, roll and pitch stay at their start values, and the
height changes slowly. What varies from walk to walk:

* speed: from rest, a raised-cosine ramp (1-3 s) to a speed in [0.10, 0.60] m/s (the
  trajectories walk at 0.18-0.6 m/s), then a new speed in the same range every 5-15 s,
  reached over another 1-3 s ramp;
* heading: any mix of a smooth slalom (amplitude 0.2-0.9 rad, wavelength 2-6 m, random
  phase) and sharp turns of ±30..±120° each completed within 0.2-0.5 m of path, 0.6-2.0 m
  apart (10 % of the walks are straight, 25 % have turns only, 25 % a slalom only);
* height: a sinusoid (amplitude up to 6 cm, period 10-40 s) plus up to two steps of
  ±3..10 cm over 1-3 s;
* start: position, world heading and (small) roll/pitch, so that invariances get tested.

The human's uncertainty is added as in :mod:`cotransport.numerics.disturbance`: r = r̃ + D·cumsum(ϖ),
ϖ ~ N(0, Σ), Σ = :func:`cotransport.numerics.dare.sigma_from_q` (q) ("std" convention) with q drawn
uniformly in [0, 0.8].

Walk i of a data set depends on (seed, stream, i) only (``numpy.random.SeedSequence``
spawn keys), so training (stream 0) and held-out evaluation (stream 1) never share a walk.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cotransport.checks import FloatArray, positive_int
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.disturbance import realized_reference, sample_disturbance
from cotransport.numerics.trajectories import DT_S

SPEED_RANGE_MPS = (0.10, 0.60)
Q_RANGE = (0.0, 0.8)
TURN_ANGLE_RANGE_RAD = (np.deg2rad(30.0), np.deg2rad(120.0))
TURN_LENGTH_RANGE_M = (0.2, 0.5)
#: Streams of :func:`synthetic_walks`: one per purpose, so their walks never coincide.
TRAIN_STREAM = 0
HELD_OUT_STREAM = 1
_FINE = 20  # arc-length grid points per sample, for integrating the heading


class Walks(NamedTuple):
    """A batch of synthetic walks at τ = 0.1 s."""

    nominal: FloatArray  # (n, T, 6) r̃, world poses [x, y, z, roll, pitch, yaw]
    realized: FloatArray  # (n, T, 6) r = r̃ + D·cumsum(ϖ)
    q: FloatArray  # (n,) disturbance strength of each walk


def smooth_step(x: FloatArray) -> FloatArray:
    """0 for x <= 0, 1 for x >= 1, raised cosine in between."""
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, 1.0)))


def _cumulative_trapezoid(f: FloatArray, x: FloatArray) -> FloatArray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(x))])


def _speed(rng: np.random.Generator, t: FloatArray) -> FloatArray:
    """Walking speed (m/s) at times ``t``: ramps between random speeds, from rest."""
    speed = np.zeros_like(t)
    level, start = 0.0, 0.0
    while start < t[-1]:
        new_level = rng.uniform(*SPEED_RANGE_MPS)
        speed += (new_level - level) * smooth_step((t - start) / rng.uniform(1.0, 3.0))
        level = new_level
        start += rng.uniform(5.0, 15.0)
    return speed


def _heading(
    rng: np.random.Generator, length_m: float, n_fine: int
) -> tuple[FloatArray, FloatArray]:
    """Heading ψ(s) on an arc-length grid of n_fine points over [0, length_m]: (s, ψ),
    ψ(0) = 0."""
    s = np.linspace(0.0, length_m, n_fine)
    psi = np.zeros_like(s)
    # 10 % straight, 25 % turns only, 25 % slalom only, 40 % both
    kind = rng.uniform()
    slalom = kind >= 0.35
    turns = 0.1 <= kind < 0.35 or kind >= 0.6
    if slalom:
        amplitude = rng.uniform(0.2, 0.9)
        wavelength = rng.uniform(2.0, 6.0)
        phase = rng.uniform(0.0, 2.0 * np.pi)
        psi += amplitude * (np.sin(2.0 * np.pi * s / wavelength + phase) - np.sin(phase))
    if turns:
        s0 = rng.uniform(0.3, 2.0)
        while s0 < length_m:
            angle = rng.choice([-1.0, 1.0]) * rng.uniform(*TURN_ANGLE_RANGE_RAD)
            psi += angle * smooth_step((s - s0) / rng.uniform(*TURN_LENGTH_RANGE_M))
            s0 += rng.uniform(0.6, 2.0)
    return s, psi


def _height(rng: np.random.Generator, t: FloatArray) -> FloatArray:
    """Height change (m) at times ``t``: a slow sinusoid and up to two smooth steps."""
    z = rng.uniform(0.0, 0.06) * np.sin(
        2.0 * np.pi * t / rng.uniform(10.0, 40.0) + rng.uniform(0.0, 2.0 * np.pi)
    )
    z -= z[0]
    for _ in range(rng.integers(0, 3)):
        step = rng.choice([-1.0, 1.0]) * rng.uniform(0.03, 0.10)
        z += step * smooth_step((t - rng.uniform(0.0, t[-1])) / rng.uniform(1.0, 3.0))
    return z


def synthetic_walk(rng: np.random.Generator, n_points: int) -> FloatArray:
    """One nominal walk r̃, (n_points, 6) world poses at τ = 0.1 s, drawn from ``rng``."""
    t = np.arange(n_points) * DT_S
    speed = _speed(rng, t)
    arc = _cumulative_trapezoid(speed, t)  # (T,) s(t)
    fine_s, fine_psi = _heading(rng, max(float(arc[-1]), 1e-6), _FINE * n_points)
    psi0 = rng.uniform(-np.pi, np.pi)
    psi = psi0 + fine_psi
    x = _cumulative_trapezoid(np.cos(psi), fine_s)
    y = _cumulative_trapezoid(np.sin(psi), fine_s)
    poses = np.empty((n_points, 6))
    poses[:, 0] = rng.uniform(-2.0, 2.0) + np.interp(arc, fine_s, x)
    poses[:, 1] = rng.uniform(-2.0, 2.0) + np.interp(arc, fine_s, y)
    poses[:, 2] = rng.uniform(0.7, 1.1) + _height(rng, t)
    poses[:, 3] = rng.uniform(-0.1, 0.1)  # the object is held level-ish, constant
    poses[:, 4] = rng.uniform(-0.1, 0.1)
    poses[:, 5] = np.interp(arc, fine_s, psi)  # the handle's yaw follows the heading
    return poses


def synthetic_walks(seed: int, n_walks: int, n_points: int, stream: int = TRAIN_STREAM) -> Walks:
    """``n_walks`` walks of ``n_points`` samples, each with its own q ∈ [0, 0.8] and ϖ.

    Args:
        seed: Master seed (an integer >= 0).
        n_walks: Number of walks.
        n_points: Samples per walk (τ = 0.1 s).
        stream: Purpose of the data (:data:`TRAIN_STREAM`, :data:`HELD_OUT_STREAM`); walks
            of different streams are independent for the same seed.
    """
    seed = positive_int(seed, "seed", minimum=0)
    n_walks = positive_int(n_walks, "n_walks")
    n_points = positive_int(n_points, "n_points", minimum=2)
    nominal = np.empty((n_walks, n_points, 6))
    realized = np.empty_like(nominal)
    q = np.empty(n_walks)
    for i in range(n_walks):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, i)))
        nominal[i] = synthetic_walk(rng, n_points)
        q[i] = rng.uniform(*Q_RANGE)
        disturbance = sample_disturbance(rng, sigma_from_q(q[i]), n_points)
        realized[i] = realized_reference(nominal[i], disturbance)
    return Walks(nominal, realized, q)
