"""Types of the compiled kernels (_kernels.c). Arrays are C-contiguous float64 buffers."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

_F = NDArray[np.floating[Any]]
_U8 = NDArray[np.uint8]
_B = NDArray[np.bool_]
_I = NDArray[np.intp]

def candidate_sets(
    nq: int, k: int, s: int, theta0: _F, offsets: _F, lower: _F, upper: _F, out: _F
) -> None: ...
def clip_command(
    nq: int, m: int, u: _F, theta: _F, lower: _F, upper: _F, u_max: _F, dt: float, out: _F
) -> None: ...
def command(
    nq: int, k: int, n: int, n_u0: int, costs: _F, best: _I, candidates: _F, u0: _F,
    theta0: _F, lower: _F, upper: _F, u_max: _F, dt: float, theta_bar_out: _F,
    u0_best_out: _F, u_out: _F,
) -> int: ...  # fmt: skip
def chain_fk(
    placements: _F, axes: _F, tip: _F, nj: int, m: int, theta: _F, dt: float,
    cos_pitch_min: float, pose_out: _F, B_out: _F, status_out: _U8,
) -> int: ...  # fmt: skip
def dare(
    m: int, nu: int, H: int, group: int, B: _F, d: _F, e0: _F, terminal_cost: _F, Q: _F,
    Rinv: _F, S: _F, J_out: _F, u0_out: _F, P0_out: _F, p0_out: _F, c0_out: _F,
) -> None: ...  # fmt: skip
def evaluate(
    placements: _F, axes: _F, tip: _F, nj: int, m: int, group: int, H: int, candidates: _F,
    base_xy: _F, theta0: _F, r_horizon: _F, score_current: int, dt: float,
    cos_pitch_min: float, kappa: float, Q: _F, Rinv: _F, S: _F, J_out: _F, u0_out: _F,
    pose_out: _F, status_out: _B,
) -> None: ...  # fmt: skip
