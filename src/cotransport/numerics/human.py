"""The simulated human and every seeded draw of a trial (paper, eq. 1 and Algorithm 1).

Trial i of a run draws its human disturbance and its candidate samples from generators
seeded by (seed, i) only: a trial gives the same numbers whatever batch, process or service
runs it, and every algorithm meets the same human (common random numbers).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from cotransport.checks import FloatArray
from cotransport.numerics.disturbance import realized_reference, sample_disturbance
from cotransport.numerics.kinematics import N_THETA
from cotransport.numerics.trajectories import DT_S, check_path

#: Fastest a person moves the handle (m/s) and turns it (rad/s): a tracked pose implying
#: more is an outlier (a marker swap, a reflection), and a recorded person moves no faster.
MAX_SPEED_MPS = 3.0
MAX_TURN_RADPS = 2.0 * np.pi
#: Tracker noise allowed on top of those speeds between two poses (m, rad).
NOISE_M = 0.02
NOISE_RAD = 0.05


def check_recording(rows: object) -> FloatArray:
    """A recorded person's handle as offsets from its first pose (:func:`check_path`), each
    step within what a person does in τ."""
    return check_path(
        rows,
        "human_recording",
        MAX_SPEED_MPS * DT_S + NOISE_M,
        MAX_TURN_RADPS * DT_S + NOISE_RAD,
        "a person's 3 m/s and 2π rad/s",
    )


class TrialRandomness(NamedTuple):
    """Every random draw of a batch of trials, from per-trial seeded generators."""

    disturbance: FloatArray  # (trials, T, 3) ϖ(0..T−1)
    candidate_noise: FloatArray  # (trials, T−1, N−1, n_theta) uniform in [−1, 1]


def human_generator(seed: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial``'s human disturbance (used by the sim too)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial, 0)))


def sampler_generator(seed: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial``'s candidate samples (used by the planner too)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial, 1)))


def candidate_noise(
    seed: int, trial: int, n_points: int, n_candidates: int, n_theta: int = N_THETA
) -> FloatArray:
    """(T−1, N−1, n_theta) uniform draws in [−1, 1] for the candidate sets of one trial."""
    sampler = sampler_generator(seed, trial)
    return sampler.uniform(-1.0, 1.0, (n_points - 1, max(n_candidates - 1, 0), n_theta))


def trial_randomness(
    seed: int,
    trials: Sequence[int],
    Sigma: FloatArray,
    n_points: int,
    n_candidates: int,
    n_theta: int = N_THETA,
) -> TrialRandomness:
    """Draws for the given trial indices. Trial i's numbers depend on (seed, i) only, so a
    trial gives the same result whatever batch it runs in, and every algorithm faces the
    same human (common random numbers)."""
    disturbance = [sample_disturbance(human_generator(seed, i), Sigma, n_points) for i in trials]
    noise = [candidate_noise(seed, i, n_points, n_candidates, n_theta) for i in trials]
    return TrialRandomness(np.stack(disturbance), np.stack(noise))


def human_path(r_tilde: FloatArray, Sigma: FloatArray, seed: int, trial: int) -> FloatArray:
    """The realized human path r = r̃ + D·cumsum(ϖ) (T, 6) of trial ``trial``: the handle the
    simulated human leads along, exactly as every backend and service draws it."""
    rng = human_generator(seed, trial)
    return realized_reference(r_tilde, sample_disturbance(rng, Sigma, len(r_tilde)))
