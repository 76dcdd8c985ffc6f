"""Robot backends: what executes a command u for τ seconds and reports the new state.

* :class:`KinematicBackend` integrates the whole-body kinematics exactly (unicycle arcs for
  the base, constant joint rates stopped at the joint limits).
* :class:`~cotransport.numerics.mujoco_backend.MujocoBackend` simulates the model file under
  MuJoCo physics (its own module: MuJoCo comes with the ``[sim]`` extra).

Both enforce the robot's own limits on whatever they are sent, like the real robot does.
:class:`ActuatedBackend` puts an actuator model (actuators.py) in front of either.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Protocol

import numpy as np

from cotransport.checks import FloatArray, finite_float
from cotransport.errors import UnknownNameError
from cotransport.numerics.actuators import IDEAL, Actuators, Motion
from cotransport.numerics.kinematics import RobotKinematics


class BackendName(StrEnum):
    """What executes the commands in simulation."""

    KINEMATIC = "kinematic"  # exact integration of the whole-body kinematics
    MUJOCO = "mujoco"  # MuJoCo physics


BACKENDS = tuple(b.value for b in BackendName)


class Backend(Protocol):
    """A batch of robots (one per trial) advanced by one control period per call."""

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        """Place every robot at base (trials, 2), pose θ (trials, 8), at rest."""
        ...

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Apply u (trials, 9) for one period; returns base_xy, θ and u as executed."""
        ...


class KinematicBackend:
    """Exact integration of the kinematic model."""

    def __init__(self, kinematics: RobotKinematics, dt_s: float) -> None:
        self.kinematics = kinematics
        self.dt_s = finite_float(dt_s, "dt_s", minimum=0.0, strict=True)
        self.base_xy: FloatArray = np.zeros((0, 2))
        self.theta: FloatArray = np.zeros((0, kinematics.n_theta))

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        self.base_xy = np.array(base_xy, dtype=np.float64)
        self.theta = np.array(theta, dtype=np.float64)

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        self.base_xy, self.theta, executed = integrate(
            self.kinematics, self.base_xy, self.theta, u, self.dt_s
        )
        return self.base_xy, self.theta, executed


def integrate(
    kinematics: RobotKinematics, base_xy: FloatArray, theta: FloatArray, u: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Apply u (trials, 9) for dt_s exactly: returns (base_xy, θ, u as executed)."""
    u = kinematics.limits.clip_command(u, theta, dt_s)
    if kinematics.translation_inputs == 2:  # (vx, vy) in the base frame, turning at η
        half_turn = 0.5 * u[:, 2] * dt_s
        heading = theta[:, 0] + half_turn
        c, s = np.cos(heading), np.sin(heading)
        scale = dt_s * np.sinc(half_turn / np.pi)  # the exact arc, as the differential's
        step = np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]])
        base_next = base_xy + scale[:, None] * step
        return base_next, kinematics.limits.clip_theta(theta + dt_s * u[:, 2:]), u
    v, eta = u[:, 0], u[:, 1]
    half_turn = 0.5 * eta * dt_s
    chord = v * dt_s * np.sinc(half_turn / np.pi)  # exact arc: chord = 2 v/η sin(η τ / 2)
    heading = theta[:, 0] + half_turn
    base_next = base_xy + chord[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    theta_next = kinematics.limits.clip_theta(theta + dt_s * u[:, 1:])
    return base_next, theta_next, u


class ActuatedBackend:
    """A backend behind actuators: each command is limited (:meth:`Actuators.limit`, from
    the previous command taken), then delayed and lagged (:class:`Motion`) before the
    backend executes it. Reports the limited command as executed: what the robot took."""

    def __init__(
        self, inner: Backend, actuators: Actuators, kinematics: RobotKinematics, dt_s: float
    ) -> None:
        self.inner, self.actuators, self.kinematics, self.dt_s = inner, actuators, kinematics, dt_s
        self.theta: FloatArray = np.zeros((0, kinematics.n_theta))
        self.taken: FloatArray = np.zeros((0, kinematics.n_input))
        self.motion = Motion(actuators, 0, dt_s, kinematics.n_input)

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        self.inner.reset(base_xy, theta)
        self.theta = np.array(theta, dtype=np.float64)
        self.taken = np.zeros((len(self.theta), self.kinematics.n_input))
        self.motion = Motion(self.actuators, len(self.theta), self.dt_s, self.kinematics.n_input)

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        self.taken = self.actuators.limit(
            u, self.taken, self.theta, self.kinematics.limits, self.dt_s
        )
        base, self.theta, _ = self.inner.step(self.motion.advance(self.taken))
        return base, self.theta, self.taken


def make_backend(
    name: str, kinematics: RobotKinematics, dt_s: float, actuators: Actuators = IDEAL
) -> Backend:
    """``"kinematic"`` or ``"mujoco"``, behind ``actuators`` unless they are ideal."""
    backend: Backend
    if name == "kinematic":
        backend = KinematicBackend(kinematics, dt_s)
    elif name == "mujoco":
        from cotransport.numerics.mujoco_backend import MujocoBackend

        backend = MujocoBackend(kinematics, dt_s)
    else:
        raise UnknownNameError("backend", name, list(BACKENDS))
    if actuators.ideal:
        return backend
    return ActuatedBackend(backend, actuators, kinematics, dt_s)
