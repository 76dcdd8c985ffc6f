"""The Fetch under MuJoCo physics: the ``mujoco`` backend of backends.py.

Velocity servos on the base's planar joints and the arm joints, a position servo holding the
torso, gravity compensated as the Fetch's controllers do, contacts off (the carried object
and the human are not simulated bodies). The differential-drive constraint is imposed by
steering the base's x/y servos along the current heading at every physics step.
"""

from __future__ import annotations

import numpy as np

from cotransport.checks import FloatArray, finite_float
from cotransport.errors import ParameterError
from cotransport.extras import requires_extra
from cotransport.numerics.kinematics import (
    RobotKinematics,
)

with requires_extra("sim", "MuJoCo backend"):
    import mujoco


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
        kinematics: RobotKinematics,
        dt_s: float,
        timestep_s: float = 0.002,
        base_gain: float = 10_000.0,
        arm_saturation: float = 0.02,
        armature: float = 0.5,
    ) -> None:
        self.kinematics = kinematics
        description = kinematics.robot.description
        if description.planar_joints is None or description.torso_joint is None:
            raise ParameterError(
                "backend", "'kinematic' for a model without planar base joints and a torso "
                "(MuJoCo drives the model's own)", "mujoco",
            )  # fmt: skip
        self._planar, self._torso_joint = description.planar_joints, description.torso_joint
        self._theta_joints = kinematics.robot.theta_joints
        self.dt_s = finite_float(dt_s, "dt_s", minimum=0.0, strict=True)
        timestep = finite_float(timestep_s, "timestep_s", minimum=0.0, strict=True)
        self.substeps = round(self.dt_s / timestep)
        if self.substeps < 1 or abs(self.substeps * timestep - self.dt_s) > 1e-9:
            raise ParameterError("timestep_s", f"a whole fraction of dt_s = {dt_s}", timestep)
        self.model = self._build(kinematics, timestep, base_gain, arm_saturation, armature)
        self._qpos = np.array([self.model.joint(n).qposadr[0] for n in self._theta_joints])
        self._base = np.array([self.model.joint(n).qposadr[0] for n in self._planar[:2]])
        self._act_theta = np.array([self.model.actuator(n).id for n in self._theta_joints])
        self._act_base = np.array([self.model.actuator(n).id for n in self._planar[:2]])
        self._torso = self.model.joint(self._torso_joint).qposadr[0]

        self.data: list[mujoco.MjData] = []

    @staticmethod
    def _build(
        kinematics: RobotKinematics,
        timestep: float,
        base_gain: float,
        arm_saturation: float,
        armature: float,
    ) -> mujoco.MjModel:
        planar = kinematics.robot.description.planar_joints or ("", "", "")
        torso = kinematics.robot.description.torso_joint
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
            if joint.name == torso:
                actuator.set_to_position(kp=20_000.0, kv=2_000.0)
            elif joint.name in planar[:2]:
                actuator.set_to_velocity(kv=base_gain)
            elif joint.name == planar[2]:  # base heading: a velocity-controlled base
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
            data.ctrl[self.model.actuator(self._torso_joint).id] = self.kinematics.torso_height_m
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
