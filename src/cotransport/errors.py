"""Exceptions of cotransport: what went wrong travels with the error, as fields."""

from __future__ import annotations

from typing import Any


class CotransportError(Exception):
    """Base class of every error raised by cotransport."""


class ParameterError(CotransportError, ValueError):
    """A parameter has the wrong shape, a non-finite value or violates a condition.

    Attributes:
        name: The parameter, as the caller spelled it (``"Q"``, ``"config.horizon"``).
        expected: The form it must have, in words (``"(6, 6) positive semi-definite"``).
        got: What was received, summarised (a shape, a value).
    """

    def __init__(self, name: str, expected: str, got: Any = None) -> None:
        self.name = name
        self.expected = expected
        self.got = got
        message = f"{name}: expected {expected}"
        if got is not None:
            message += f", got {got}"
        super().__init__(message)


class RefusedValueError(ParameterError):
    """A value a validating model refused, with the model's own reason (``expected``)."""

    def __init__(self, name: str, reason: str) -> None:
        self.name = name
        self.expected = reason
        self.got = None
        CotransportError.__init__(self, f"{name}: {reason}")


class UnknownNameError(ParameterError):
    """A name (variant, trajectory, backend...) is not one of the known ones."""

    def __init__(self, name: str, value: str, valid: list[str]) -> None:
        self.valid = valid
        super().__init__(name, "one of " + ", ".join(repr(v) for v in valid), repr(value))


class GimbalLockError(CotransportError):
    """The end-effector pitch is too close to ±π/2 for roll-pitch-yaw rates to exist.

    The state s = [x, y, z, roll, pitch, yaw] of the paper uses Z-Y-X Euler angles, whose
    rates are undefined at pitch = ±π/2. Rather than switching to another representation
    behind the user's back, the kinematics refuse configurations within
    ``margin_rad`` of the singularity; the planner drops such candidates.

    Attributes:
        pitch_rad: The offending pitch.
        margin_rad: The refused band around ±π/2.
    """

    def __init__(self, pitch_rad: float, margin_rad: float) -> None:
        self.pitch_rad = pitch_rad
        self.margin_rad = margin_rad
        super().__init__(
            f"end-effector pitch {pitch_rad:.6f} rad is within {margin_rad} rad of ±π/2, "
            "where roll-pitch-yaw rates are undefined"
        )


class MissingExtraError(CotransportError, ImportError):
    """A role of cotransport was imported without the extra that installs its packages.

    Attributes:
        role: What needs it, in words (``"the simulator"``).
        extra: The extra that installs it (``"sim"``).
        module: The module that is missing (``"mujoco"``).
    """

    def __init__(self, role: str, extra: str, module: str) -> None:
        self.role = role
        self.extra = extra
        self.module = module
        super().__init__(
            f"cotransport's {role} needs the [{extra}] extra ({module} is not installed): "
            f"pip install 'cotransport[{extra}]'",
            name=module,
        )
