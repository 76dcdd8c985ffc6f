"""Whole-body kinematics of a robot: EE pose s and input matrix B(θ) of the paper.

Every dimension follows from the robot's description (numerics/robots.py); the module's
names (N_THETA, N_INPUT, THETA_JOINTS, …) are the Fetch's, the wire's dimensions. For the
Fetch (DESIGN.md): θ = [φ, 7 arm joints], u = [v, η, 7 arm joint rates] ∈ R⁹ and
s = [x, y, z, roll, pitch, yaw] in the world frame, with Z-Y-X Euler angles. The EE position
in the frame Ξ (the world frame translated to the base, not rotated) depends on θ only, which
is why the base heading φ joins the arm joints.

The robot's model file (the Fetch's: ``assets/fetch.urdf``) is the only description of its
kinematics. Two evaluators read it:

* :meth:`RobotKinematics.evaluate` runs the compiled kernel on any batch of configurations,
  with the joint placements, axes and limits read from the file's joints (urdf.py; no
  hand-written kinematics);
* :meth:`RobotKinematics.ee_pose_pinocchio` / :meth:`~RobotKinematics.input_matrix_pinocchio`
  call Pinocchio on the same file (the reference, one configuration at a time; Pinocchio
  comes with the ``[test]`` extra). Tests hold the two equal to 1e-12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from cotransport.checks import FloatArray, as_float_array, finite_float
from cotransport.errors import GimbalLockError, ParameterError
from cotransport.extras import requires_extra
from cotransport.numerics import _kernels
from cotransport.numerics.robots import (
    FETCH,
    FETCH_ROBOT,
    BaseType,
    Robot,
    RobotDescription,
    load_robot,
)
from cotransport.numerics.urdf import relative

#: The Fetch's facts, from its description (numerics/robots.py): the names the code imports.
MODEL_PATH = FETCH_ROBOT.model_path
BASE_JOINTS: tuple[str, str, str] = FETCH.planar_joints or ("", "", "")
TORSO_JOINT = FETCH.torso_joint or ""
ARM_JOINTS = FETCH_ROBOT.arm_joints
#: The joints of θ, in order: base heading φ, then the arm.
THETA_JOINTS = FETCH_ROBOT.theta_joints
EE_FRAME = FETCH.tool_frame
N_THETA = FETCH_ROBOT.n_theta
N_INPUT = FETCH_ROBOT.n_input

#: Configurations whose EE pitch lies within this band of ±π/2 are refused (GimbalLockError).
GIMBAL_LOCK_MARGIN_RAD = 0.01

#: Torso height used unless configured (m); mid-travel of the lift.
DEFAULT_TORSO_HEIGHT_M = FETCH_ROBOT.held[TORSO_JOINT]

#: θ at the start of a trial: heading 0, elbow bent, gripper level and 0.92 m ahead of the
#: base at 0.91 m height (torso 0.2 m). Planar, so roll = pitch = yaw = 0 exactly, and
#: away from joint limits and singularities (smallest singular value of J about 0.2).
CARRY_POSTURE = FETCH.carry_posture

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


class Chain(NamedTuple):
    """The θ joints as the compiled kernel reads them (read from the model file, urdf.py)."""

    placements: FloatArray  # (8, 12): joint frame in the previous joint's moving frame, R | p
    axes: FloatArray  # (8, 3): rotation axes in the joint frames
    tip: FloatArray  # (12,): EE frame in the last joint's moving frame


class Evaluation(NamedTuple):
    """Kinematics of a batch of configurations θ (shape (..., 8))."""

    ee_pose_xi: FloatArray  # (..., 6): EE position in Ξ, then roll, pitch, yaw
    B: FloatArray  # (..., 6, m): input matrix of s(k+1) = s(k) + B u(k); the Fetch's m = 9
    gimbal_locked: NDArray[np.bool_]  # (...,): pitch within GIMBAL_LOCK_MARGIN_RAD of ±π/2


@dataclass(frozen=True)
class Limits:
    """Position limits of θ and speed limits of u, read from the model file.

    Attributes:
        theta_lower: (8,) lower position limits (rad); -inf for continuous joints and φ.
        theta_upper: (8,) upper position limits (rad); +inf for continuous joints and φ.
        u_max: (9,) symmetric speed limits of u: v (m/s), η and the arm joints (rad/s);
            an omnidirectional base's (10,): vx, vy (m/s), η and the arm joints.
        translation_inputs: The base's inputs before θ's rates in u: 1 (v), or 2 (vx, vy).
    """

    theta_lower: FloatArray
    theta_upper: FloatArray
    u_max: FloatArray
    translation_inputs: int = 1

    def __post_init__(self) -> None:
        for name in ("theta_lower", "theta_upper", "u_max"):  # as the kernels read them
            value = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            object.__setattr__(self, name, value)

    def clip_theta(self, theta: FloatArray) -> FloatArray:
        """θ projected into its position limits."""
        return np.clip(theta, self.theta_lower, self.theta_upper)

    def at_position_limit(self, theta: FloatArray, atol: float = 1e-6) -> NDArray[np.bool_]:
        """(...,) whether any bounded joint of θ (..., 8) sits at one of its limits."""
        bounded = np.isfinite(self.theta_lower)
        theta = np.asarray(theta)[..., bounded]
        return np.asarray(
            (
                np.isclose(theta, self.theta_lower[bounded], atol=atol)
                | np.isclose(theta, self.theta_upper[bounded], atol=atol)
            ).any(axis=-1)
        )

    def rate_bounds(self, theta: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """The interval of rates (..., 8) of θ's joints that :meth:`clip_command` allows."""
        u_max = self.u_max[self.translation_inputs :]
        theta = np.asarray(theta, dtype=np.float64)
        with np.errstate(invalid="ignore", over="ignore"):  # θ infinite or huge
            low = np.maximum(np.minimum((self.theta_lower - theta) / dt_s, u_max), -u_max)
            high = np.maximum(np.minimum((self.theta_upper - theta) / dt_s, u_max), -u_max)
        lost = ~np.isfinite(theta)
        if lost.any():  # a joint whose position is unknown does not move
            low, high = np.where(lost, 0.0, low), np.where(lost, 0.0, high)
        return low, high

    def clip_command(self, u: FloatArray, theta: FloatArray, dt_s: float) -> FloatArray:
        """u (..., 9) within the speed limits, and slowed so that θ + τ·u[1:] stays within
        the position limits, whatever u and θ (..., 8) hold.

        A joint outside its limits may only move back towards them (at most at its speed
        limit); a non-finite θ stops its joint; a non-finite entry of u is 0 (NaN) or the
        limit of its sign (±inf). The result is always finite and within ±u_max.

        :meth:`rate_bounds`' rule, joint by joint in the compiled kernel: in numpy it is a
        dozen operations on a few numbers, and it runs on every command.
        """
        u = np.ascontiguousarray(u, dtype=np.float64)
        if self.translation_inputs == 2:  # vx alone, then [vy, η, arm] as [v, η, arm]
            vx = np.nan_to_num(np.clip(u[..., :1], -self.u_max[0], self.u_max[0]), nan=0.0)
            inner = Limits(self.theta_lower, self.theta_upper, self.u_max[1:])
            return np.concatenate([vx, inner.clip_command(u[..., 1:], theta, dt_s)], axis=-1)
        lanes = u.shape[:-1]
        theta = np.ascontiguousarray(theta, dtype=np.float64)
        if theta.shape[:-1] != lanes:
            theta = np.ascontiguousarray(np.broadcast_to(theta, (*lanes, theta.shape[-1])))
        out = np.empty_like(u)
        _kernels.clip_command(
            len(self.theta_lower), u.size // u.shape[-1], u, theta,
            self.theta_lower, self.theta_upper, self.u_max, float(dt_s), out,
        )  # fmt: skip
        return out


class RobotKinematics:
    """A robot's whole-body kinematics, from its description, with the held joints fixed.

    Args:
        robot: The robot (a description, or one already loaded); the Fetch by default.
        torso_height_m: The torso joint's position (m), within its limits; None: the
            description's.
        model_path: Another model file for the same description (tests).

    Raises:
        ParameterError: A torso height outside the lift's travel, a robot without a torso
            given a height, or a description the model file contradicts.
    """

    def __init__(
        self,
        robot: Robot | RobotDescription = FETCH,
        torso_height_m: float | None = None,
        model_path: Path | None = None,
    ) -> None:
        description = robot.description if isinstance(robot, Robot) else robot
        if model_path is not None:
            description = replace(description, model=str(model_path))
        torso_name = description.torso_joint
        if torso_height_m is not None:
            if torso_name is None:
                raise ParameterError("torso_height_m", f"none: {description.name} has no torso")
            loaded = load_robot(description)
            torso = loaded.urdf.joints[torso_name]
            height = finite_float(torso_height_m, "torso_height_m")
            if not torso.lower <= height <= torso.upper:
                raise ParameterError(
                    "torso_height_m", f"a height in [{torso.lower}, {torso.upper}] m", height
                )
            description = description.with_held(torso_name, height)
        self.robot = load_robot(description)
        #: The base's inputs before θ's rates in u: v, or vx and vy.
        self.translation_inputs = 1 if description.base is BaseType.DIFFERENTIAL else 2
        self.urdf = self.robot.urdf
        self.model_path = self.robot.model_path
        self.torso_height_m = self.robot.held[torso_name] if torso_name else 0.0
        self.n_theta = self.robot.n_theta
        self.n_input = self.robot.n_input
        self.tool_frame = description.tool_frame
        self.limits = self._read_limits()
        self.chain = self._read_chain()

    @property
    def carry_posture(self) -> FloatArray:
        """(n_theta,) θ at the start of a trial, the description's."""
        return np.array(self.robot.description.carry_posture)

    # ------------------------------------------------------------------ model facts

    def _read_limits(self) -> Limits:
        arm = [self.urdf.joints[name] for name in self.robot.arm_joints]
        planar = self.robot.description.planar_joints
        heading = self.urdf.joints[planar[2]] if planar is not None else None
        lower = [heading.lower if heading else -math.inf] + [j.lower for j in arm]
        upper = [heading.upper if heading else math.inf] + [j.upper for j in arm]
        # v, η: the base controller's speed limits (the Fetch's model stores them as its
        # planar joints' velocities; other robots' from the description or the wheels)
        speed = [*self.robot.base_speed] + [j.velocity for j in arm]
        return Limits(
            theta_lower=np.array(lower),  # -inf for continuous joints and φ
            theta_upper=np.array(upper),
            u_max=np.array(speed),
            translation_inputs=self.translation_inputs,
        )

    def _read_chain(self) -> Chain:
        """Placements and axes of the θ joints at θ = 0, base at the origin, torso fixed."""
        frames = self.urdf.placements(self.tool_frame, self.robot.held)
        placements = np.empty((self.n_theta, 12))
        axes = np.empty((self.n_theta, 3))
        previous: FloatArray = np.eye(4)
        for i, name in enumerate(self.robot.theta_joints):
            if name in frames:
                axes[i] = _AXES[self.urdf.revolute_axis(name)]
                frame = frames[name]
            else:  # the heading the model leaves out: about the base link's z axis
                axes[i] = _AXES["Z"]
                frame = self.robot.base_frame
            placement = relative(previous, frame)
            placements[i, :9] = placement[:3, :3].reshape(9)
            placements[i, 9:] = placement[:3, 3]
            previous = frame
        tip = relative(previous, frames[self.tool_frame])
        return Chain(placements, axes, np.concatenate([tip[:3, :3].reshape(9), tip[:3, 3]]))

    # ------------------------------------------------------------------ Pinocchio (reference)

    @cached_property
    def _pin(self) -> Any:
        with requires_extra("test", "reference kinematics (Pinocchio)"):
            import pinocchio
        return pinocchio

    @cached_property
    def model(self) -> Any:
        """Pinocchio's model of the file (the reference evaluator's); a planar root joint
        where the file has no joints for the base."""
        if self.robot.description.planar_joints is not None:
            return self._pin.buildModelFromUrdf(str(self.model_path))
        return self._pin.buildModelFromUrdf(str(self.model_path), self._pin.JointModelPlanar())

    @cached_property
    def data(self) -> Any:
        return self.model.createData()

    def _joint(self, name: str) -> int:
        return int(self.model.getJointId(name))

    def _velocity_column(self, name: str) -> int:
        """Pinocchio's velocity index of θ's joint ``name`` (the planar root's rotation for
        a heading the file leaves out)."""
        if name in self.urdf.joints:
            return int(self.model.joints[self._joint(name)].idx_v)
        return int(self.model.joints[self._joint("root_joint")].idx_v) + 2

    def configuration(self, base_xy: FloatArray, theta: FloatArray) -> FloatArray:
        """Pinocchio configuration q for the base position [x, y] and θ (φ is θ[0])."""
        q = self._pin.neutral(self.model)
        planar = self.robot.description.planar_joints
        values: dict[str, Any] = {}
        if planar is not None:
            values = {planar[0]: base_xy[0], planar[1]: base_xy[1]}
        else:  # the planar root: x, y, cos φ, sin φ
            root = self.model.joints[self._joint("root_joint")]
            q[root.idx_q : root.idx_q + 4] = (
                base_xy[0],
                base_xy[1],
                np.cos(theta[0]),
                np.sin(theta[0]),
            )
        values.update(self.robot.held)
        values.update(zip(self.robot.theta_joints, theta, strict=True))
        for name, value in values.items():
            if name not in self.urdf.joints:
                continue  # the heading, set above
            joint = self.model.joints[self._joint(name)]
            if joint.nq == 2:
                q[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                q[joint.idx_q] = value
        return q

    def ee_pose_pinocchio(self, base_xy: FloatArray, theta: FloatArray) -> FloatArray:
        """World EE pose [x, y, z, roll, pitch, yaw] by Pinocchio."""
        pin = self._pin
        q = self.configuration(base_xy, theta)
        pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.model.getFrameId(self.tool_frame)]
        return np.concatenate([placement.translation, pin.rpy.matrixToRpy(placement.rotation)])

    def input_matrix_pinocchio(self, theta: FloatArray, dt_s: float) -> FloatArray:
        """B(θ) (6, m) from Pinocchio's frame Jacobian and the Euler-rate map."""
        pin = self._pin
        q = self.configuration(np.zeros(2), theta)
        ee_frame = self.model.getFrameId(self.tool_frame)
        J = pin.computeFrameJacobian(self.model, self.data, q, ee_frame, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(self.model, self.data, ee_frame)
        rpy = pin.rpy.matrixToRpy(self.data.oMf[ee_frame].rotation)
        if abs(np.cos(rpy[1])) < np.sin(GIMBAL_LOCK_MARGIN_RAD):
            raise GimbalLockError(float(rpy[1]), GIMBAL_LOCK_MARGIN_RAD)
        columns = [self._velocity_column(n) for n in self.robot.theta_joints]
        J_theta = J[:, columns]
        J_theta[3:] = pin.rpy.computeRpyJacobianInverse(rpy, pin.WORLD) @ J_theta[3:]
        B = np.zeros((6, self.n_input))
        B[0, 0] = np.cos(theta[0])
        B[1, 0] = np.sin(theta[0])
        if self.translation_inputs == 2:
            B[0, 1] = -np.sin(theta[0])
            B[1, 1] = np.cos(theta[0])
        B[:, self.translation_inputs :] = J_theta
        return dt_s * B

    # ------------------------------------------------------------------ batched kernel

    def evaluate(self, theta: FloatArray, dt_s: float) -> Evaluation:
        """EE pose in Ξ and B(θ) for a batch of configurations θ (..., n_theta), in one call.

        Configurations at gimbal lock are flagged, not raised: their B rows are left zero
        except the base column. Use :meth:`evaluate_checked` to raise instead.
        """
        theta = np.ascontiguousarray(theta, dtype=np.float64)
        batch = theta.shape[:-1]
        m = math.prod(batch)
        pose = np.empty((*batch, 6))
        B = np.empty((*batch, 6, self.n_theta + 1))
        status = np.empty(batch, dtype=np.uint8)
        _kernels.chain_fk(
            *self.chain, self.n_theta, m, theta, float(dt_s),
            np.sin(GIMBAL_LOCK_MARGIN_RAD), pose, B, status,
        )  # fmt: skip
        if self.translation_inputs == 2:  # vy: the base's y axis, (−sin φ, cos φ) in the world
            vy = np.zeros((*batch, 6, 1))
            vy[..., 0, 0] = -dt_s * np.sin(theta[..., 0])
            vy[..., 1, 0] = dt_s * np.cos(theta[..., 0])
            B = np.concatenate([B[..., :1], vy, B[..., 1:]], axis=-1)
        return Evaluation(pose, B, status.view(np.bool_))

    def evaluate_checked(self, theta: FloatArray, dt_s: float) -> Evaluation:
        """:meth:`evaluate` after validating θ, raising :class:`GimbalLockError` if any
        configuration is at gimbal lock."""
        theta = as_float_array(theta, "theta", (*np.shape(theta)[:-1], self.n_theta))
        dt = finite_float(dt_s, "dt_s", minimum=0.0, strict=True)
        result = self.evaluate(theta, dt)
        if np.any(result.gimbal_locked):
            pitch = float(result.ee_pose_xi[..., 4][result.gimbal_locked].flat[0])
            raise GimbalLockError(pitch, GIMBAL_LOCK_MARGIN_RAD)
        return result

    def ee_pose(self, base_xy: FloatArray, theta: FloatArray) -> FloatArray:
        """World EE pose (..., 6) for base positions (..., 2) and θ (..., n_theta), by the
        kernel."""
        pose = self.evaluate(theta, 1.0).ee_pose_xi
        pose[..., :2] += base_xy
        return pose


class FetchKinematics(RobotKinematics):
    """The Fetch model with the torso lift fixed at ``torso_height_m``.

    Args:
        torso_height_m: Torso lift position (m), within the joint's limits.
        model_path: The URDF to load; the project's own model by default.

    Raises:
        ParameterError: A torso height outside the lift's travel.
    """

    def __init__(
        self, torso_height_m: float = DEFAULT_TORSO_HEIGHT_M, model_path: Path = MODEL_PATH
    ) -> None:
        super().__init__(FETCH, torso_height_m, None if model_path == MODEL_PATH else model_path)
