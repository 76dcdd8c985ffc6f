"""End-effector poses [x, y, z, roll, pitch, yaw]: angle wrapping and pose errors."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.floating[Any]]

#: Slice of the orientation part (Z-Y-X Euler angles) of a pose.
ANGLES = slice(3, 6)


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap angles to (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2.0 * np.pi)


def pose_error(pose: FloatArray, reference: FloatArray) -> FloatArray:
    """``pose - reference`` with the angle differences wrapped to (-π, π]; shapes (..., 6)."""
    error = np.subtract(pose, reference)
    error[..., ANGLES] = wrap_angle(error[..., ANGLES])
    return error


def unwrap_poses(poses: FloatArray) -> FloatArray:
    """Make the angles of a pose sequence (n, 6) continuous along the first axis."""
    out = np.array(poses, dtype=np.float64)
    out[:, ANGLES] = np.unwrap(out[:, ANGLES], axis=0)
    return out
