"""Robot descriptions: the Fetch's as before, TIAGo's against Pinocchio, mistakes named."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from cotransport.apps.experiments import robot_weights, run_trials
from cotransport.errors import ParameterError, UnknownNameError
from cotransport.numerics import actuators, dare, kinematics
from cotransport.numerics.candidates import DESIGNS, DesignName
from cotransport.numerics.kinematics import FetchKinematics, RobotKinematics
from cotransport.numerics.planning import Planner, PlannerConfig, Variant
from cotransport.numerics.pose import pose_error
from cotransport.numerics.robots import (
    FETCH,
    FETCH_ROBOT,
    PR2,
    TIAGO,
    BaseType,
    RobotDescription,
    load_robot,
    model_file,
    robot,
)
from cotransport.spec import RunSpec

DT = 0.1

# C_total (float.hex) and the SHA-256 of the EE paths (float64 bytes) of 3 trials, seed 7,
# before the robot descriptions (commit 97ad613), from:
#   PYTHONPATH=src python -c 'import hashlib, numpy as np
#   from cotransport.apps.experiments import robot_weights, run_trials
#   from cotransport.numerics.planning import Variant; from cotransport.spec import RunSpec
#   for t in "AB":
#       for v in (Variant.PO_HU, Variant.NPO_HU):
#           r = run_trials(RunSpec(trajectory=t, trials=3, seed=7, algorithms=[v]), v, range(3))
#           print(t, v, [float(c).hex() for c in r.cost_total],
#                 hashlib.sha256(np.ascontiguousarray(r.ee_poses).tobytes()).hexdigest())'
# and, with actuators="fetch", PO-HU on A, 2 trials. That was the default design of its day,
# named `nullspace` since (`guarded` the default now), so the runs here name it.
FETCH_BEFORE = {
    ("A", Variant.PO_HU, "ideal"): (
        ["0x1.4907ddd9357c8p+9", "0x1.46c8f8ec8a836p+9", "0x1.65b2795fa9f48p+9"],
        "0b03f5dfd2ad23f971ad10cd8747cc4b5cf631cf47c9e8bdab8874a7fac2b9cb",
    ),
    ("A", Variant.NPO_HU, "ideal"): (
        ["0x1.1422ea5b04cbep+10", "0x1.e4820bf42fc52p+9", "0x1.d3367a9e65381p+9"],
        "7ac3e1de522624251556e8b36484332e2a935160202a52e97b00d04c1296e23e",
    ),
    ("B", Variant.PO_HU, "ideal"): (
        ["0x1.4c638452fa522p+9", "0x1.a98fd642affe0p+10", "0x1.490c1691c9a6cp+9"],
        "c9fd2d6df38afa0ce7b543f1f85200a7788658be714e59f84f559cfe29097dd8",
    ),
    ("B", Variant.NPO_HU, "ideal"): (
        ["0x1.6405e07c61190p+12", "0x1.94527705d04f3p+11", "0x1.29cc018160375p+10"],
        "fb26d22d8d8acf643deb4382707b5f0534b3fc4a72b1d00bc9cd12fdf0e96f0d",
    ),
    ("A", Variant.PO_HU, "fetch"): (
        ["0x1.d4ef17f548c28p+9", "0x1.c4dcc5c23e979p+9"],
        "b37837b58f3221eee2a06c2767bbc4d0f3a7d3a2aef89ac48c17169eabf1fc0d",
    ),
}


@pytest.mark.parametrize(("trajectory", "variant", "actuator"), sorted(FETCH_BEFORE))
def test_the_fetch_from_its_record_runs_as_before(
    trajectory: str, variant: Variant, actuator: str
) -> None:
    costs, paths = FETCH_BEFORE[(trajectory, variant, actuator)]
    spec = RunSpec(
        trajectory=trajectory, trials=len(costs), seed=7, algorithms=[variant],
        actuators=actuator, design="nullspace",
    )  # fmt: skip
    for kin in (None, RobotKinematics(FETCH)):
        result = run_trials(spec, variant, range(len(costs)), kinematics=kin)
        assert [float(c).hex() for c in result.cost_total] == costs
        ee = np.ascontiguousarray(result.ee_poses).tobytes()
        assert hashlib.sha256(ee).hexdigest() == paths


def test_the_fetchs_facts_come_from_its_record() -> None:
    assert (kinematics.N_THETA, kinematics.N_INPUT, dare.NU) == (8, 9, 9)
    assert kinematics.THETA_JOINTS == (
        "base_yaw_joint", "shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint",
        "elbow_flex_joint", "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
    )  # fmt: skip
    assert kinematics.EE_FRAME == "gripper_link"
    assert kinematics.DEFAULT_TORSO_HEIGHT_M == 0.2
    assert kinematics.CARRY_POSTURE == (0.0, 0.0, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0)
    assert actuators.FETCH.wheel_speed == 17.4 * 0.0605
    assert actuators.FETCH.track == actuators.IDEAL.track == 0.37476
    assert FETCH_ROBOT.n_input == 9
    assert FETCH.namespace == "fetch0"
    assert robot("fetch") is FETCH
    assert robot("tiago") is TIAGO
    with pytest.raises(UnknownNameError):
        robot("r2d2")
    fetch, general = FetchKinematics(0.23), RobotKinematics(FETCH, 0.23)
    for a, b in zip(fetch.chain, general.chain, strict=True):
        assert a.tobytes() == b.tobytes()


# ---------------------------------------------------------------------------------- TIAGo


@pytest.fixture(scope="module")
def tiago() -> RobotKinematics:
    return RobotKinematics(TIAGO)


def random_theta(kin: RobotKinematics, rng: np.random.Generator, n: int) -> np.ndarray:
    lo = np.where(np.isfinite(kin.limits.theta_lower), kin.limits.theta_lower, -np.pi)
    hi = np.where(np.isfinite(kin.limits.theta_upper), kin.limits.theta_upper, np.pi)
    return rng.uniform(lo, hi, (n, kin.n_theta))


def test_tiagos_dimensions_wheels_and_limits_are_its_models(tiago: RobotKinematics) -> None:
    loaded = tiago.robot
    assert loaded.arm_joints == tuple(f"arm_{i}_joint" for i in range(1, 8))
    assert (tiago.n_theta, tiago.n_input) == (8, 9)
    assert tiago.torso_height_m == 0.15
    assert (loaded.wheel_radius_m, loaded.track_m) == (0.0985, 0.2022 + 0.2022)
    assert loaded.wheel_speed_m_s == 10.152284264 * 0.0985
    rim = loaded.wheel_speed_m_s
    assert rim is not None
    assert tuple(tiago.limits.u_max[:2]) == (rim, 2 * rim / 0.4044)
    model = pin.buildModelFromUrdf(str(loaded.model_path))
    for i, name in enumerate(loaded.arm_joints):
        joint = model.joints[model.getJointId(name)]
        assert tiago.limits.u_max[i + 2] == model.velocityLimit[joint.idx_v]
        assert tiago.limits.theta_lower[i + 1] == model.lowerPositionLimit[joint.idx_q]
        assert tiago.limits.theta_upper[i + 1] == model.upperPositionLimit[joint.idx_q]
    assert np.isinf(tiago.limits.theta_lower[0])
    assert np.isinf(tiago.limits.theta_upper[0])


def test_tiagos_kernel_equals_pinocchio(tiago: RobotKinematics) -> None:
    rng = np.random.default_rng(2)
    thetas = random_theta(tiago, rng, 200)
    base_xy = rng.uniform(-3, 3, (200, 2))
    result = tiago.evaluate(thetas, DT)
    poses = tiago.ee_pose(base_xy, thetas)
    for i in np.flatnonzero(~result.gimbal_locked):
        ref = tiago.ee_pose_pinocchio(base_xy[i], thetas[i])
        assert np.max(np.abs(pose_error(poses[i], ref))) < 1e-12
        np.testing.assert_allclose(
            result.B[i], tiago.input_matrix_pinocchio(thetas[i], DT), rtol=0, atol=1e-12
        )


def test_tiagos_input_matrix_matches_finite_differences(tiago: RobotKinematics) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for theta in random_theta(tiago, rng, 20):
        B = tiago.evaluate_checked(theta, DT).B
        fd = np.empty((6, tiago.n_theta))
        for j in range(tiago.n_theta):
            step = np.zeros(tiago.n_theta)
            step[j] = h
            plus = tiago.ee_pose(np.zeros(2), theta + step)
            minus = tiago.ee_pose(np.zeros(2), theta - step)
            fd[:, j] = pose_error(plus, minus) / (2 * h)
        np.testing.assert_allclose(B[:, 1:] / DT, fd, rtol=0, atol=1e-6)
        phi = theta[0]
        np.testing.assert_allclose(B[:, 0], DT * np.array([np.cos(phi), np.sin(phi), 0, 0, 0, 0]))


def test_tiagos_carry_posture_is_chosen_as_the_fetchs(tiago: RobotKinematics) -> None:
    """Gripper level and ahead of the base, away from the limits and from singularities."""
    theta = tiago.carry_posture
    pose = tiago.ee_pose(np.zeros(2), theta)
    assert np.max(np.abs(pose[3:])) < 1e-12
    assert abs(pose[1]) < 1e-12
    assert 0.7 < pose[0] < 0.75
    assert 0.9 < pose[2] < 0.92
    lower, upper = tiago.limits.theta_lower[1:], tiago.limits.theta_upper[1:]
    assert np.min(np.minimum(theta[1:] - lower, upper - theta[1:])) > 0.57
    J = tiago.evaluate(theta, 1.0).B[:, 1:]
    assert np.linalg.svd(J, compute_uv=False)[-1] > 0.17


def test_the_torso_height_is_held_where_asked() -> None:
    low, high = RobotKinematics(TIAGO, 0.0), RobotKinematics(TIAGO, 0.35)
    lift = high.ee_pose(np.zeros(2), TIAGO_POSTURE) - low.ee_pose(np.zeros(2), TIAGO_POSTURE)
    np.testing.assert_allclose(lift, [0, 0, 0.35, 0, 0, 0], atol=1e-12)
    with pytest.raises(ParameterError, match="torso_height_m"):
        RobotKinematics(TIAGO, 0.4)


TIAGO_POSTURE = np.array(TIAGO.carry_posture)


@pytest.mark.parametrize("trajectory", ["A", "B"])
def test_tiago_runs_in_process(tiago: RobotKinematics, trajectory: str) -> None:
    spec = RunSpec(trajectory=trajectory, trials=2, seed=0, algorithms=[Variant.PO_HU])
    result = run_trials(spec, Variant.PO_HU, range(2), kinematics=tiago)
    assert np.all(np.isfinite(result.cost_total))
    assert np.all(result.cost_total > 0)
    nominal = spec.nominal(tiago)
    np.testing.assert_allclose(result.ee_poses[:, 0], np.broadcast_to(nominal[0], (2, 6)))
    assert not tiago.limits.at_position_limit(result.thetas).all(axis=1).any()


# ---------------------------------------------------------------------------------- mistakes


def tiago_without_limit(tmp_path: Path, joint: str) -> Path:
    text = model_file(TIAGO.model).read_text()
    start = text.index(f'<joint name="{joint}" type="revolute">')
    limit = text.index("<limit", start)
    end = text.index("/>", limit) + 2
    path = tmp_path / "tiago_broken.urdf"
    path.write_text(text[:limit] + text[end:])
    return path


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"tool_frame": "hand_link"}, "tool_frame"),  # unknown tool frame
        ({"base_link": "head_2_link"}, "base_link"),  # the chain does not reach the base
        ({"arm_root": "head_1_link"}, "arm_root"),
        ({"held": (), "torso_joint": None}, "held"),  # the torso neither held nor in θ
        ({"held": ()}, "torso_joint"),
        ({"held": (("torso_lift_joint", 0.5),)}, "held.torso_lift_joint"),
        ({"base": BaseType.OMNIDIRECTIONAL}, "base"),  # two unsteered wheels
        ({"wheels": ("wheel_left_joint",)}, "base"),
        ({"wheels": ("wheel_right_joint", "wheel_left_joint")}, "wheels"),
        ({"wheels": ("arm_1_joint", "arm_2_joint")}, "wheels"),
        ({"carry_posture": (0.0,) * 7}, "carry_posture"),
        ({"speed_caps": (1.0,) * 8}, "speed_caps"),
        ({"model": "no/such/robot.urdf"}, "model"),
    ],
)
def test_a_mistake_fails_at_load_naming_its_field(change: dict[str, object], field: str) -> None:
    description = replace(TIAGO, **change)  # type: ignore[arg-type]
    with pytest.raises(ParameterError) as caught:
        load_robot(description)
    assert caught.value.name == field, caught.value


def test_a_joint_without_limits_fails_at_load(tmp_path: Path) -> None:
    broken = replace(TIAGO, model=str(tiago_without_limit(tmp_path, "arm_4_joint")))
    with pytest.raises(ParameterError) as caught:
        load_robot(broken)
    assert caught.value.name == "arm joint arm_4_joint"


def test_a_robot_of_ones_own() -> None:
    """A record of one's own (here the Fetch's, renamed) loads as the ones that come."""
    mine = RobotDescription(
        name="mine",
        model=str(FETCH_ROBOT.model_path),
        base=BaseType.DIFFERENTIAL,
        base_link="base_link",
        arm_root="torso_lift_link",
        tool_frame="gripper_link",
        carry_posture=FETCH.carry_posture,
        namespace="mine0",
        held=(("torso_lift_joint", 0.2),),
        planar_joints=("base_x_joint", "base_y_joint", "base_yaw_joint"),
    )
    kin = RobotKinematics(mine)
    assert kin.chain.placements.tobytes() == FetchKinematics().chain.placements.tobytes()
    assert (kin.robot.wheel_radius_m, kin.robot.track_m) == (None, None)


def test_the_mujoco_backend_refuses_a_model_without_planar_joints(
    tiago: RobotKinematics,
) -> None:
    from cotransport.numerics.backends import make_backend

    with pytest.raises(ParameterError) as caught:
        make_backend("mujoco", tiago, DT)
    assert caught.value.name == "backend"


def test_a_model_from_a_missing_package_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib.metadata import PackageNotFoundError

    from cotransport.errors import MissingExtraError
    from cotransport.numerics import robots

    def missing(name: str) -> None:
        raise PackageNotFoundError(name)

    monkeypatch.setattr(robots, "distribution", missing)
    with pytest.raises(MissingExtraError) as caught:
        model_file(TIAGO.model)
    assert (caught.value.extra, caught.value.module) == ("robots", "example-robot-data")


# ---------------------------------------------------------------------------------- PR2


@pytest.fixture(scope="module")
def pr2() -> RobotKinematics:
    return RobotKinematics(PR2)


def test_an_omnidirectional_base_adds_vy_and_nothing_else(pr2: RobotKinematics) -> None:
    assert (pr2.n_theta, pr2.n_input, pr2.translation_inputs) == (8, 10, 2)
    assert pr2.robot.input_names[:3] == ("vx", "vy", "eta")
    rng = np.random.default_rng(5)
    thetas = random_theta(pr2, rng, 200)
    base_xy = rng.uniform(-3, 3, (200, 2))
    result = pr2.evaluate(thetas, DT)
    poses = pr2.ee_pose(base_xy, thetas)
    for i in np.flatnonzero(~result.gimbal_locked):
        ref = pr2.ee_pose_pinocchio(base_xy[i], thetas[i])
        assert np.max(np.abs(pose_error(poses[i], ref))) < 1e-12
        np.testing.assert_allclose(
            result.B[i], pr2.input_matrix_pinocchio(thetas[i], DT), rtol=0, atol=1e-12
        )
    phi = thetas[:, 0]
    np.testing.assert_allclose(result.B[:, 0, 1], -DT * np.sin(phi), rtol=0, atol=1e-15)
    np.testing.assert_allclose(result.B[:, 1, 1], DT * np.cos(phi), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(result.B[:, 2:, :2], 0.0)
    # moving the base by (vx, vy) in its own frame moves the EE by the same in the world
    theta = thetas[0]
    step = 1e-4 * np.array([np.cos(phi[0]) * 0.3 - np.sin(phi[0]) * 0.7,
                            np.sin(phi[0]) * 0.3 + np.cos(phi[0]) * 0.7])  # fmt: skip
    moved = pose_error(pr2.ee_pose(step, theta), pr2.ee_pose(np.zeros(2), theta))
    np.testing.assert_allclose(moved, result.B[0, :, :2] @ [0.3, 0.7] * 1e-4 / DT, atol=1e-15)


def test_pr2s_input_matrix_matches_finite_differences(pr2: RobotKinematics) -> None:
    rng = np.random.default_rng(6)
    h = 1e-6
    for theta in random_theta(pr2, rng, 20):
        B = pr2.evaluate_checked(theta, DT).B
        fd = np.empty((6, pr2.n_theta))
        for j in range(pr2.n_theta):
            step = np.zeros(pr2.n_theta)
            step[j] = h
            plus = pr2.ee_pose(np.zeros(2), theta + step)
            minus = pr2.ee_pose(np.zeros(2), theta - step)
            fd[:, j] = pose_error(plus, minus) / (2 * h)
        np.testing.assert_allclose(B[:, 2:] / DT, fd, rtol=0, atol=1e-6)


def test_pr2s_carry_posture_and_limits(pr2: RobotKinematics) -> None:
    pose = pr2.ee_pose(np.zeros(2), pr2.carry_posture)
    assert np.max(np.abs(pose[3:])) < 1e-12
    assert abs(pose[1]) < 1e-12
    assert 0.7 < pose[0] < 0.72
    J = pr2.evaluate(pr2.carry_posture, 1.0).B[:, 2:]
    assert np.linalg.svd(J, compute_uv=False)[-1] > 0.25
    assert tuple(pr2.limits.u_max[:3]) == (1.0, 1.0, 1.0)
    # vx on its own, then [vy, η, arm] as a differential base's [v, η, arm]
    theta = pr2.carry_posture
    u = np.array([[2.0, -3.0, 0.5, np.nan, 0.0, 100.0, 0.0, 0.0, 0.0, np.inf]])
    clipped = pr2.limits.clip_command(u, theta[None], DT)
    assert clipped[0, 0] == 1.0
    assert clipped[0, 1] == -1.0
    assert clipped[0, 3] == 0.0
    low, high = pr2.limits.rate_bounds(theta, DT)
    assert np.all(clipped[0, 2:] >= low)
    assert np.all(clipped[0, 2:] <= high)
    assert clipped[0, 9] == pr2.limits.u_max[9]


def test_the_scoring_without_the_fused_kernel_is_the_kernels() -> None:
    """The pass an omnidirectional base is scored with, on the Fetch: the fused kernel's."""
    from cotransport.numerics.dare import CostWeights
    from cotransport.numerics.planning import ScoreError, _score_in_numpy, score_candidates

    kin = FetchKinematics()
    rng = np.random.default_rng(7)
    theta0 = kin.carry_posture + rng.uniform(-0.2, 0.2, (3, kin.n_theta))
    candidates = theta0[:, None] + rng.uniform(-0.05, 0.05, (3, 6, kin.n_theta))
    candidates[:, 0] = theta0
    base_xy = rng.uniform(-1, 1, (3, 2))
    r = kin.ee_pose(base_xy, theta0)[:, None] + rng.normal(0, 0.02, (3, 9, 6))
    weights = CostWeights.paper(1000.0, 0.4, kappa=2.0)
    for error in (ScoreError.CANDIDATE, ScoreError.CURRENT):
        fused = score_candidates(kin, weights, candidates, base_xy, theta0, r, DT, error)
        plain = _score_in_numpy(kin, weights, candidates, base_xy, theta0, r, DT, error)
        np.testing.assert_allclose(plain.cost, fused.cost, rtol=1e-12)
        np.testing.assert_allclose(plain.u0, fused.u0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(plain.ee_pose, fused.ee_pose, rtol=0, atol=1e-12)


def test_an_omnidirectional_base_moves_on_the_exact_arc(pr2: RobotKinematics) -> None:
    from cotransport.numerics.backends import integrate

    theta = pr2.carry_posture[None] + 0.0
    theta[0, 0] = 0.3
    u = np.zeros((1, pr2.n_input))
    u[0, :3] = 0.4, -0.3, 0.8
    base, theta_next, _ = integrate(pr2, np.zeros((1, 2)), theta, u, DT)
    steps, xy, phi = 10_000, np.zeros(2), 0.3  # the same motion in fine Euler steps
    for _ in range(steps):
        heading = phi + 0.5 * 0.8 * DT / steps
        c, s = np.cos(heading), np.sin(heading)
        xy += DT / steps * np.array([c * 0.4 + s * 0.3, s * 0.4 - c * 0.3])
        phi += 0.8 * DT / steps
    np.testing.assert_allclose(base[0], xy, rtol=0, atol=1e-12)
    assert theta_next[0, 0] == pytest.approx(0.3 + 0.08)


@pytest.mark.parametrize("trajectory", ["A", "B"])
def test_pr2_runs_in_process(pr2: RobotKinematics, trajectory: str) -> None:
    for variant in (Variant.PO_HU, Variant.NPO_HU):
        spec = RunSpec(trajectory=trajectory, trials=2, seed=0, algorithms=[variant])
        result = run_trials(spec, variant, range(2), kinematics=pr2)
        assert np.all(np.isfinite(result.cost_total))
        assert result.commands.shape[-1] == 10
        assert np.max(np.abs(result.commands[..., 1])) > 0.01  # it drives sideways
        assert np.all(np.abs(result.commands) <= pr2.limits.u_max)
        start = spec.nominal(pr2)[0]
        np.testing.assert_allclose(result.ee_poses[:, 0], np.broadcast_to(start, (2, 6)))
    spec = RunSpec(trajectory=trajectory, R=np.eye(9).tolist())
    with pytest.raises(ParameterError) as caught:
        run_trials(spec, Variant.PO_HU, [0], kinematics=pr2)
    assert caught.value.name == "R"


def test_actuators_that_do_not_fit_the_robot_fail_naming_their_field(
    pr2: RobotKinematics,
) -> None:
    """The actuator models are a differential base's (wheels, [v, η, arm]): on the PR2 they
    are refused at the start of a run, as are per-input caps sized for another robot's u."""
    spec = RunSpec(trajectory="A", n_points=5, actuators="fetch")
    with pytest.raises(ParameterError) as caught:
        run_trials(spec, Variant.PO_HU, [0], kinematics=pr2)
    assert caught.value.name == "actuators"
    assert "omnidirectional" in str(caught.value)
    short = actuators.Actuators(name="mine", speed=(1.0,) * 8)
    with pytest.raises(ParameterError) as caught:
        short.check_fits(FetchKinematics().robot)
    assert caught.value.name == "actuators.speed"
    actuators.PRESETS["fetch"].check_fits(FetchKinematics().robot)  # the Fetch's own fit
    actuators.IDEAL.check_fits(pr2.robot)  # ideal ones fit any robot


def test_pr2_looks_ahead(pr2: RobotKinematics) -> None:
    """Sequences of pose changes on an omnidirectional base: the pose change rides on the
    arm's inputs, after [vx, vy], and the command stays within the limits."""
    weights = robot_weights(RunSpec(), pr2)
    assert weights is not None
    design = replace(DESIGNS[DesignName.GUARDED], lookahead=3, beam=3)
    planner = Planner(pr2, PlannerConfig(weights, n_candidates=12, design=design))
    r = RunSpec(trajectory="B").nominal(pr2)[None, 120 : 120 + 8 + 3]  # H + depth − 1 + 1
    theta0 = np.asarray(pr2.carry_posture)[None]
    noise = np.random.default_rng(3).uniform(-1.0, 1.0, (1, 11, len(pr2.carry_posture)))
    plan = planner.plan(np.zeros((1, 2)), theta0, r, noise, 0)
    assert plan.u.shape == (1, 10)
    assert np.all(np.isfinite(plan.u))
    assert np.all(np.abs(plan.u) <= pr2.limits.u_max)


# ---------------------------------------------------------------------------------- files

TIAGO_TOML = f"""
name = "tiago"
model = "{TIAGO.model}"
base = "differential"
base_link = "base_footprint"
arm_root = "torso_lift_link"
tool_frame = "arm_tool_link"
carry_posture = [{", ".join(repr(v) for v in TIAGO.carry_posture)}]
namespace = "tiago0"
torso_joint = "torso_lift_joint"
wheels = ["wheel_left_joint", "wheel_right_joint"]

[held]
torso_lift_joint = 0.15
"""


def test_a_description_file_is_the_record(tmp_path: Path) -> None:
    path = tmp_path / "tiago.toml"
    path.write_text(TIAGO_TOML)
    assert robot(str(path)) == TIAGO
    broken = tiago_without_limit(tmp_path, "arm_2_joint")
    path.write_text(TIAGO_TOML.replace(TIAGO.model, broken.name))  # relative to the file
    mine = robot(str(path))
    assert mine.model == str(broken)
    with pytest.raises(ParameterError) as caught:
        load_robot(mine)
    assert caught.value.name == "arm joint arm_2_joint"


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('namespace = "tiago0"', 'namespace = "tiago0"\ncolour = "white"', "colour"),
        ('tool_frame = "arm_tool_link"\n', "", "tool_frame"),
        ('base = "differential"', 'base = "legged"', "base"),
        ("torso_lift_joint = 0.15", 'torso_lift_joint = "high"', "held.torso_lift_joint"),
        ('namespace = "tiago0"', "namespace = 0", "namespace"),
        ("carry_posture = [", 'carry_posture = ["up", ', "carry_posture"),
        ('name = "tiago"', 'name = "tiago', "robot"),
    ],
)
def test_a_description_files_mistake_names_its_field(
    tmp_path: Path, old: str, new: str, field: str
) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(TIAGO_TOML.replace(old, new))
    with pytest.raises(ParameterError) as caught:
        robot(str(path))
    assert caught.value.name == field


def test_pr2s_scores_are_theorem_1_candidate_by_candidate(pr2: RobotKinematics) -> None:
    """J* and u*(0) of the PR2's candidates (u ∈ R¹⁰): the paper's recursion, in numpy."""
    from cotransport.numerics.dare import CostWeights, dare_reference
    from cotransport.numerics.planning import ScoreError, score_candidates

    rng = np.random.default_rng(8)
    theta0 = pr2.carry_posture[None] + rng.uniform(-0.1, 0.1, (2, pr2.n_theta))
    candidates = theta0[:, None] + rng.uniform(-0.05, 0.05, (2, 4, pr2.n_theta))
    base_xy = rng.uniform(-1, 1, (2, 2))
    r = pr2.ee_pose(base_xy, theta0)[:, None] + rng.normal(0, 0.02, (2, 6, 6))
    weights = CostWeights.paper(500.0, 0.4, kappa=2.5, n_input=pr2.n_input)
    scores = score_candidates(
        pr2, weights, candidates, base_xy, theta0, r, DT, ScoreError.CANDIDATE
    )
    for g in range(2):
        for i in range(4):
            theta = candidates[g, i]
            B = pr2.input_matrix_pinocchio(theta, DT)
            e0 = pose_error(pr2.ee_pose_pinocchio(base_xy[g], theta), r[g, 0])
            kappa_term = 2.5 * float(np.sum((theta - theta0[g]) ** 2))
            ref = dare_reference(B, r[g], e0, weights, kappa_term)
            assert scores.cost[g, i] == pytest.approx(ref.cost, rel=1e-9)
            np.testing.assert_allclose(scores.u0[g, i], ref.u0, rtol=0, atol=1e-9)
