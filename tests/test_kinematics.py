"""The one Fetch model file, seen by Pinocchio, MuJoCo and the batched kernel."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from cotransport.errors import GimbalLockError, ParameterError
from cotransport.numerics.kinematics import (
    ARM_JOINTS,
    EE_FRAME,
    MODEL_PATH,
    THETA_JOINTS,
    FetchKinematics,
)
from cotransport.numerics.pose import pose_error, wrap_angle

DT = 0.1


@pytest.fixture(scope="module")
def kin() -> FetchKinematics:
    return FetchKinematics(torso_height_m=0.23)


def random_theta(kin: FetchKinematics, rng: np.random.Generator, n: int) -> np.ndarray:
    lo = np.where(np.isfinite(kin.limits.theta_lower), kin.limits.theta_lower, -np.pi)
    hi = np.where(np.isfinite(kin.limits.theta_upper), kin.limits.theta_upper, np.pi)
    return rng.uniform(lo, hi, (n, 8))


def pinocchio_chain(kin: FetchKinematics) -> tuple[np.ndarray, np.ndarray]:
    """The θ joints' placements (8, 12) and the EE frame's (12,), by Pinocchio's model."""
    model, data = kin.model, kin.data
    pin.forwardKinematics(model, data, kin.configuration(np.zeros(2), np.zeros(8)))
    pin.updateFramePlacements(model, data)
    rows, previous = [], pin.SE3.Identity()
    for name in THETA_JOINTS:
        placement = previous.inverse() * data.oMi[model.getJointId(name)]
        rows.append(np.concatenate([placement.rotation.reshape(9), placement.translation]))
        previous = data.oMi[model.getJointId(name)]
    tip = previous.inverse() * data.oMf[model.getFrameId(EE_FRAME)]
    return np.array(rows), np.concatenate([tip.rotation.reshape(9), tip.translation])


@pytest.mark.parametrize("torso_height_m", [0.0, 0.23, 0.38615])
def test_the_files_chain_and_limits_are_pinocchios(torso_height_m: float) -> None:
    kin = FetchKinematics(torso_height_m)
    placements, tip = pinocchio_chain(kin)
    np.testing.assert_allclose(kin.chain.placements, placements, rtol=0, atol=1e-15)
    np.testing.assert_allclose(kin.chain.tip, tip, rtol=0, atol=1e-15)
    model = kin.model
    for i, name in enumerate(THETA_JOINTS):
        joint = model.joints[model.getJointId(name)]
        assert (
            joint.shortname().removeprefix("JointModel")[-1] == "XYZ"[np.argmax(kin.chain.axes[i])]
        )
        assert kin.limits.u_max[i + 1] == model.velocityLimit[joint.idx_v]
        if joint.nq == 1:  # bounded; continuous joints (nq = 2) have none
            assert kin.limits.theta_lower[i] == model.lowerPositionLimit[joint.idx_q]
            assert kin.limits.theta_upper[i] == model.upperPositionLimit[joint.idx_q]
        else:
            assert np.isinf(kin.limits.theta_lower[i])
            assert np.isinf(kin.limits.theta_upper[i])
    base_x = model.joints[model.getJointId("base_x_joint")]
    assert kin.limits.u_max[0] == model.velocityLimit[base_x.idx_v]


def test_pinocchio_and_mujoco_agree(kin: FetchKinematics) -> None:
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    data = mujoco.MjData(model)
    body = model.body(EE_FRAME).id
    rng = np.random.default_rng(1)
    for theta in random_theta(kin, rng, 50):
        base_xy = rng.uniform(-5, 5, 2)
        values = {"base_x_joint": base_xy[0], "base_y_joint": base_xy[1]}
        values["torso_lift_joint"] = kin.torso_height_m
        values.update(zip(THETA_JOINTS, theta, strict=True))
        for name, value in values.items():
            data.qpos[model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        mj_pose = np.concatenate(
            [data.xpos[body], pin.rpy.matrixToRpy(data.xmat[body].reshape(3, 3))]
        )
        pin_pose = kin.ee_pose_pinocchio(base_xy, theta)
        assert np.max(np.abs(pose_error(mj_pose, pin_pose))) < 1e-9


def test_kernel_equals_pinocchio(kin: FetchKinematics) -> None:
    rng = np.random.default_rng(2)
    thetas = random_theta(kin, rng, 200)
    base_xy = rng.uniform(-3, 3, (200, 2))
    result = kin.evaluate(thetas, DT)
    assert not result.gimbal_locked.any()
    poses = kin.ee_pose(base_xy, thetas)
    for i in range(len(thetas)):
        ref = kin.ee_pose_pinocchio(base_xy[i], thetas[i])
        assert np.max(np.abs(pose_error(poses[i], ref))) < 1e-12
        np.testing.assert_allclose(
            result.B[i], kin.input_matrix_pinocchio(thetas[i], DT), rtol=0, atol=1e-12
        )


def test_jacobian_matches_finite_differences(kin: FetchKinematics) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for theta in random_theta(kin, rng, 20):
        B = kin.input_matrix_pinocchio(theta, DT)
        fd = np.empty((6, 8))
        for j in range(8):
            step = np.zeros(8)
            step[j] = h
            plus = kin.ee_pose_pinocchio(np.zeros(2), theta + step)
            minus = kin.ee_pose_pinocchio(np.zeros(2), theta - step)
            fd[:, j] = pose_error(plus, minus) / (2 * h)
        np.testing.assert_allclose(B[:, 1:] / DT, fd, rtol=0, atol=1e-6)


def test_first_column_is_the_differential_drive(kin: FetchKinematics) -> None:
    """Driving forward at v moves the EE by τ v (cos φ, sin φ) and changes no angle."""
    rng = np.random.default_rng(4)
    for theta in random_theta(kin, rng, 10):
        B = kin.input_matrix_pinocchio(theta, DT)
        phi = theta[0]
        np.testing.assert_allclose(B[:, 0], DT * np.array([np.cos(phi), np.sin(phi), 0, 0, 0, 0]))
        eps = 1e-4
        moved = kin.ee_pose_pinocchio(eps * np.array([np.cos(phi), np.sin(phi)]), theta)
        still = kin.ee_pose_pinocchio(np.zeros(2), theta)
        np.testing.assert_allclose(pose_error(moved, still) / eps, B[:, 0] / DT, atol=1e-9)


def test_angles_are_wrapped() -> None:
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    err = pose_error(np.array([0, 0, 0, 0, 0, 3.1]), np.array([0, 0, 0, 0, 0, -3.1]))
    assert err[5] == pytest.approx(6.2 - 2 * np.pi)


def test_gimbal_lock_raises_a_clear_error(kin: FetchKinematics) -> None:
    """Gripper pointing straight down: pitch = lift + elbow + wrist = π/2 in a planar pose."""
    theta = np.array([0.0, 0.0, -0.6, 0.0, 1.6, 0.0, np.pi / 2 - 1.0, 0.0])
    with pytest.raises(GimbalLockError) as info:
        kin.input_matrix_pinocchio(theta, DT)
    assert abs(info.value.pitch_rad - np.pi / 2) < 1e-9
    assert kin.evaluate(theta[None], DT).gimbal_locked.tolist() == [True]
    with pytest.raises(GimbalLockError):
        kin.evaluate_checked(theta, DT)
    # just outside the margin the rates exist and stay finite
    theta[6] -= 0.02
    assert np.all(np.isfinite(kin.evaluate_checked(theta, DT).B))


def test_limits_come_from_the_model(kin: FetchKinematics) -> None:
    assert kin.limits.u_max[0] == pytest.approx(1.0)  # base forward speed
    assert kin.limits.u_max[1] == pytest.approx(4.5)  # base yaw rate
    i = 1 + ARM_JOINTS.index("shoulder_lift_joint")
    assert (kin.limits.theta_lower[i], kin.limits.theta_upper[i]) == (-1.221, 1.518)
    assert np.isinf(kin.limits.theta_upper[THETA_JOINTS.index("wrist_roll_joint")])


def test_bad_inputs(kin: FetchKinematics) -> None:
    with pytest.raises(ParameterError, match="torso_height_m"):
        FetchKinematics(torso_height_m=0.5)
    with pytest.raises(ParameterError, match="theta"):
        kin.evaluate_checked(np.zeros(7), DT)
    with pytest.raises(ParameterError, match="theta"):
        kin.evaluate_checked(np.full(8, np.nan), DT)
    with pytest.raises(ParameterError, match="dt_s"):
        kin.evaluate_checked(np.zeros(8), 0.0)
