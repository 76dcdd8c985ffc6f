"""The command for actuators with acceleration limits: the MPC's input with its rate paid.

The paper's MPC (dare.py) knows nothing of accelerations: each period it asks for the whole
correction at once. Where the actuators can change a rate only by a·τ per period, the
command then arrives in slices, and by the time it has caught up the error has gone past
zero: the loop overshoots (trajectory B under the Fetch's arm accelerations,
docs/results.md "Actuators"). This is the same horizon problem at the chosen pose, with
the change of input paid as well, from the command in effect u(−1):

    min Σ_{k=1..H} ‖e(k)‖²_Q + Σ_{k=0..H−1} ‖u(k)‖²_R + ‖u(k) − u(k−1)‖²_W
    e(k+1) = e(k) + B̄ u(k) + d(k)

with W = w·diag(1/(a·τ)²), so a change of one period's largest acceleration costs w. Its
state is z = [e; u(−1)] (15 entries), solved by the backward Riccati recursion with the
cross term; W = 0 gives the paper's u*(0) (the disturbance's term is a constant, it does not
move u*(0)). Only the planner's command uses it: candidates are still scored by the paper's
J*, and ideal actuators never reach this module.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cotransport.checks import FloatArray
from cotransport.numerics.dare import NU, NX

#: w: the weight of one period's largest change of an input, fitted on trajectory A's
#: PO-HU with the Fetch's actuators (docs/results.md, "Actuators").
RATE_WEIGHT = 0.1


def rate_weight(
    acceleration: Sequence[float] | FloatArray, dt_s: float, weight: float = RATE_WEIGHT
) -> FloatArray:
    """W (9, 9) = w·diag(1/(a·τ)²)."""
    return weight * np.diag(1.0 / (np.asarray(acceleration, dtype=np.float64) * dt_s) ** 2)


def rate_aware_input(
    B: FloatArray,
    e0: FloatArray,
    d: FloatArray,
    u_before: FloatArray,
    Q: FloatArray,
    R: FloatArray,
    W: FloatArray,
) -> FloatArray:
    """u*(0) (lanes, 9) of the problem above.

    Args:
        B: (lanes, 6, 9) B̄ at the chosen poses.
        e0: (lanes, 6) the error to start from.
        d: (lanes, H, 6) the reference's steps d(k) = r̃(k) − r̃(k+1) (dare.reference_steps).
        u_before: (lanes, 9) the command in effect, u(−1).
        Q, R, W: the weights (6, 6), (9, 9), (9, 9).
    """
    lanes, steps = d.shape[:2]
    # P = [[Pee, Peu], [Peuᵀ, Puu]] over z = [e; u(k − 1)]; with z's dynamics
    # [[I, 0], [0, 0]] z + [B̄; I] u the blocks have short updates (X = B̄ᵀPee + Peuᵀ):
    #   Hu = R + W + B̄ᵀPee B̄ + B̄ᵀPeu + Peuᵀ B̄ + Puu,   u*(k) = −Hu⁻¹(X e − W u(k−1) + q)
    #   Pee ← Q + Pee − Xᵀ Hu⁻¹ X,   Peu ← Xᵀ Hu⁻¹ W,   Puu ← W − W Hu⁻¹ W
    Bt = np.swapaxes(B, 1, 2)
    Pee = np.broadcast_to(Q, (lanes, NX, NX)).copy()  # terminal: ‖e(H)‖²_Q
    Peu = np.zeros((lanes, NX, NU))
    Puu = np.zeros((lanes, NU, NU))
    pe, pu = np.zeros((lanes, NX)), np.zeros((lanes, NU))
    Hinv: FloatArray = np.zeros((lanes, NU, NU))
    X: FloatArray = np.zeros((lanes, NU, NX))
    offset = np.zeros((lanes, NU))
    for k in range(steps - 1, -1, -1):
        PeeB = Pee @ B
        X = Bt @ Pee + np.swapaxes(Peu, 1, 2)
        Hu = R + W + Bt @ PeeB + Bt @ Peu + np.swapaxes(Bt @ Peu, 1, 2) + Puu
        Hinv = np.linalg.inv(Hu)
        ahead_e = (Pee @ d[:, k, :, None])[:, :, 0] + pe  # P c + p, c = [d(k); 0]
        ahead_u = (np.swapaxes(Peu, 1, 2) @ d[:, k, :, None])[:, :, 0] + pu
        offset = (Hinv @ ((Bt @ ahead_e[:, :, None])[:, :, 0] + ahead_u)[:, :, None])[:, :, 0]
        HX = Hinv @ X
        Pee = Q + Pee - np.swapaxes(X, 1, 2) @ HX
        Pee = 0.5 * (Pee + np.swapaxes(Pee, 1, 2))
        Peu = np.swapaxes(X, 1, 2) @ Hinv @ W
        Puu = W - W @ Hinv @ W
        pe = ahead_e - (np.swapaxes(X, 1, 2) @ offset[:, :, None])[:, :, 0]
        pu = offset @ W  # W symmetric: W offset
    feedback = (X @ e0[:, :, None])[:, :, 0] - u_before @ W
    return -(Hinv @ feedback[:, :, None])[:, :, 0] - offset
