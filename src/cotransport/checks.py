"""Boundary validation: arrays of the right shape, finite, and matrices of the right kind."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cotransport.errors import ParameterError

FloatArray = NDArray[np.floating[Any]]


def as_float_array(value: Any, name: str, shape: tuple[int | None, ...]) -> FloatArray:
    """Convert ``value`` to a finite float64 array of the given shape.

    Args:
        value: Anything ``numpy.asarray`` accepts.
        name: The parameter's name, for the error message.
        shape: Expected shape; ``None`` matches any length on that axis.

    Raises:
        ParameterError: Wrong number of dimensions or axis lengths, or a NaN/inf entry.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(name, "an array of numbers", type(value).__name__) from exc
    expected = "(" + ", ".join("n" if n is None else str(n) for n in shape) + ")"
    if array.ndim != len(shape) or any(
        n is not None and n != m for n, m in zip(shape, array.shape, strict=True)
    ):
        raise ParameterError(name, f"shape {expected}", f"shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ParameterError(name, "finite values", "NaN or inf")
    return array


def symmetric_matrix(value: Any, name: str, n: int, *, definite: bool) -> FloatArray:
    """A finite, symmetric ``(n, n)`` matrix, positive definite or semi-definite.

    Raises:
        ParameterError: Not square, not symmetric within 1e-9 relative, or an eigenvalue
            below zero (semi-definite) or not above zero (definite).
    """
    matrix = as_float_array(value, name, (n, n))
    scale = max(1.0, float(np.max(np.abs(matrix))))
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-9 * scale):
        raise ParameterError(name, f"a symmetric ({n}, {n}) matrix", "an asymmetric one")
    smallest = float(np.linalg.eigvalsh(0.5 * (matrix + matrix.T))[0])
    kind = "positive definite" if definite else "positive semi-definite"
    tolerance = 1e-12 * scale
    if (definite and smallest <= tolerance) or (not definite and smallest < -tolerance):
        raise ParameterError(
            name, f"a {kind} ({n}, {n}) matrix", f"smallest eigenvalue {smallest:.3g}"
        )
    return 0.5 * (matrix + matrix.T)


def positive_int(value: Any, name: str, minimum: int = 1) -> int:
    """An integer no smaller than ``minimum`` (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ParameterError(name, f"an integer >= {minimum}", repr(value))
    return int(value)


def finite_float(
    value: Any, name: str, *, minimum: float | None = None, strict: bool = False
) -> float:
    """A finite float, optionally bounded below (``strict`` excludes the bound)."""
    if isinstance(value, bool):
        raise ParameterError(name, "a number", repr(value))
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(name, "a number", repr(value)) from exc
    if not np.isfinite(number):
        raise ParameterError(name, "a finite number", repr(value))
    if minimum is not None and (number < minimum or (strict and number == minimum)):
        raise ParameterError(name, f"a number {'>' if strict else '>='} {minimum}", repr(value))
    return number
