"""Robot backends: what executes a command u for τ seconds and reports the new state.

* :class:`KinematicBackend` integrates the whole-body kinematics exactly (unicycle arcs for
  the base, constant joint rates stopped at the joint limits).
* :class:`MujocoBackend` simulates the model file under MuJoCo physics: velocity servos on
  the base's planar joints and the arm joints, a position servo holding the torso, gravity
  compensated as the Fetch's controllers do, contacts off (the carried object and the human
  are not simulated bodies). The differential-drive constraint is imposed by steering the
  base's x/y servos along the current heading at every physics step.

Both enforce the robot's own limits on whatever they are sent, like the real robot does.
:class:`ActuatedBackend` puts an actuator model (actuators.py) in front of either.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Protocol

import mujoco
import numpy as np

from cotransport.checks import FloatArray, finite_float
from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics.actuators import IDEAL, Actuators, Motion
from cotransport.numerics.kinematics import (
    BASE_JOINTS,
    THETA_JOINTS,
    TORSO_JOINT,
    FetchKinematics,
)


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

    def __init__(self, kinematics: FetchKinematics, dt_s: float) -> None:
        self.kinematics = kinematics
        self.dt_s = finite_float(dt_s, "dt_s", minimum=0.0, strict=True)
        self.base_xy: FloatArray = np.zeros((0, 2))
        self.theta: FloatArray = np.zeros((0, 8))

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        self.base_xy = np.array(base_xy, dtype=np.float64)
        self.theta = np.array(theta, dtype=np.float64)

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        self.base_xy, self.theta, executed = integrate(
            self.kinematics, self.base_xy, self.theta, u, self.dt_s
        )
        return self.base_xy, self.theta, executed


def integrate(
    kinematics: FetchKinematics, base_xy: FloatArray, theta: FloatArray, u: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Apply u (trials, 9) for dt_s exactly: returns (base_xy, θ, u as executed)."""
    u = kinematics.limits.clip_command(u, theta, dt_s)
    v, eta = u[:, 0], u[:, 1]
    half_turn = 0.5 * eta * dt_s
    chord = v * dt_s * np.sinc(half_turn / np.pi)  # exact arc: chord = 2 v/η sin(η τ / 2)
    heading = theta[:, 0] + half_turn
    base_next = base_xy + chord[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    theta_next = kinematics.limits.clip_theta(theta + dt_s * u[:, 1:])
    return base_next, theta_next, u


class MujocoBackend:
    """The Fetch model under MuJoCo physics, one simulated robot per trial.

    Args:
        kinematics: The model (its file and torso height are used).
        dt_s: Control period τ (s).
        timestep_s: Physics step (s); τ must be a whole number of them.
        base_gain: Velocity-servo gain of the base's planar joints (N·s/m); with the base's
            70 kg, a 7 ms velocity time constant.
        arm_saturation: Velocity error (rad/s) at which an arm servo reaches its joint's
            effort limit from the model file; the gain is effort / arm_saturation.
        armature: Reflected rotor inertia of every joint (kg·m²): geared joints are stiff
            against the reaction of the base's rotation, and stiff servos stay stable.
    """

    def __init__(
        self,
        kinematics: FetchKinematics,
        dt_s: float,
        timestep_s: float = 0.002,
        base_gain: float = 10_000.0,
        arm_saturation: float = 0.02,
        armature: float = 0.5,
    ) -> None:
        self.kinematics = kinematics
        self.dt_s = finite_float(dt_s, "dt_s", minimum=0.0, strict=True)
        timestep = finite_float(timestep_s, "timestep_s", minimum=0.0, strict=True)
        self.substeps = round(self.dt_s / timestep)
        if self.substeps < 1 or abs(self.substeps * timestep - self.dt_s) > 1e-9:
            raise ParameterError("timestep_s", f"a whole fraction of dt_s = {dt_s}", timestep)
        self.model = self._build(kinematics, timestep, base_gain, arm_saturation, armature)
        self._qpos = np.array([self.model.joint(n).qposadr[0] for n in THETA_JOINTS])
        self._base = np.array([self.model.joint(n).qposadr[0] for n in BASE_JOINTS[:2]])
        self._act_theta = np.array([self.model.actuator(n).id for n in THETA_JOINTS])
        self._act_base = np.array([self.model.actuator(n).id for n in BASE_JOINTS[:2]])
        self._torso = self.model.joint(TORSO_JOINT).qposadr[0]

        self.data: list[mujoco.MjData] = []

    @staticmethod
    def _build(
        kinematics: FetchKinematics,
        timestep: float,
        base_gain: float,
        arm_saturation: float,
        armature: float,
    ) -> mujoco.MjModel:
        spec = mujoco.MjSpec.from_file(str(kinematics.model_path))
        spec.option.timestep = timestep
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # stiff servos
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        for body in spec.bodies:
            body.gravcomp = 1.0
        for joint in spec.joints:  # reflected rotor inertia of geared joints
            joint.armature = armature
        for joint in spec.joints:
            actuator = spec.add_actuator(
                name=joint.name, target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            if joint.name == TORSO_JOINT:
                actuator.set_to_position(kp=20_000.0, kv=2_000.0)
            elif joint.name in BASE_JOINTS[:2]:
                actuator.set_to_velocity(kv=base_gain)
            elif joint.name == THETA_JOINTS[0]:  # base heading: a velocity-controlled base
                actuator.set_to_velocity(kv=base_gain / 2.0)
            else:
                # a gain above what the effort limit allows makes the clamped servo oscillate
                effort = joint.actfrcrange[1] if joint.actfrclimited else 100.0
                actuator.set_to_velocity(kv=effort / arm_saturation)
        return spec.compile()

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        self.data = []
        for xy, th in zip(base_xy, theta, strict=True):
            data = mujoco.MjData(self.model)
            data.qpos[self._base] = xy
            data.qpos[self._qpos] = th
            data.qpos[self._torso] = self.kinematics.torso_height_m
            data.ctrl[self.model.actuator(TORSO_JOINT).id] = self.kinematics.torso_height_m
            mujoco.mj_forward(self.model, data)
            self.data.append(data)

    def state(self) -> tuple[FloatArray, FloatArray]:
        base = np.array([d.qpos[self._base] for d in self.data])
        theta = np.array([d.qpos[self._qpos] for d in self.data])
        return base, theta

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        _, theta = self.state()
        u = self.kinematics.limits.clip_command(u, theta, self.dt_s)
        yaw = self._qpos[0]
        for data, command in zip(self.data, u, strict=True):
            data.ctrl[self._act_theta] = command[1:]
            for _ in range(self.substeps):
                phi = data.qpos[yaw]
                data.ctrl[self._act_base] = command[0] * np.cos(phi), command[0] * np.sin(phi)
                mujoco.mj_step(self.model, data)
        base, theta = self.state()
        return base, theta, u


class ActuatedBackend:
    """A backend behind actuators: each command is limited (:meth:`Actuators.limit`, from
    the previous command taken), then delayed and lagged (:class:`Motion`) before the
    backend executes it. Reports the limited command as executed: what the robot took."""

    def __init__(
        self, inner: Backend, actuators: Actuators, kinematics: FetchKinematics, dt_s: float
    ) -> None:
        self.inner, self.actuators, self.kinematics, self.dt_s = inner, actuators, kinematics, dt_s
        self.theta: FloatArray = np.zeros((0, 8))
        self.taken: FloatArray = np.zeros((0, 9))
        self.motion = Motion(actuators, 0, dt_s)

    def reset(self, base_xy: FloatArray, theta: FloatArray) -> None:
        self.inner.reset(base_xy, theta)
        self.theta = np.array(theta, dtype=np.float64)
        self.taken = np.zeros((len(self.theta), 9))
        self.motion = Motion(self.actuators, len(self.theta), self.dt_s)

    def step(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        self.taken = self.actuators.limit(
            u, self.taken, self.theta, self.kinematics.limits, self.dt_s
        )
        base, self.theta, _ = self.inner.step(self.motion.advance(self.taken))
        return base, self.theta, self.taken


def make_backend(
    name: str, kinematics: FetchKinematics, dt_s: float, actuators: Actuators = IDEAL
) -> Backend:
    """``"kinematic"`` or ``"mujoco"``, behind ``actuators`` unless they are ideal."""
    backend: Backend
    if name == "kinematic":
        backend = KinematicBackend(kinematics, dt_s)
    elif name == "mujoco":
        backend = MujocoBackend(kinematics, dt_s)
    else:
        raise UnknownNameError("backend", name, list(BACKENDS))
    if actuators.ideal:
        return backend
    return ActuatedBackend(backend, actuators, kinematics, dt_s)
