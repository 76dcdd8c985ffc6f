"""Types of the compiled kernels (_kernels.c). Arrays are C-contiguous float64 buffers."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

_F = NDArray[np.floating[Any]]
_U8 = NDArray[np.uint8]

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
    pose_out: _F, status_out: _U8,
) -> None: ...  # fmt: skip
