"""The model file's reader against Pinocchio's, on a chain with rotated joint origins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from cotransport.errors import ParameterError
from cotransport.numerics.urdf import UrdfModel, relative, rotation_rpy

CHAIN = """<robot name="chain">
  <link name="root"/><link name="a"/><link name="b"/><link name="c"/><link name="tip"/>
  <joint name="slide" type="prismatic">
    <parent link="root"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="0.5"/>
  </joint>
  <joint name="turn" type="revolute">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.4 0.0 -0.1" rpy="-1.2 0.4 0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1.5"/>
  </joint>
  <joint name="spin" type="continuous">
    <parent link="b"/><child link="c"/>
    <origin xyz="0 0.25 0.05" rpy="0.5 0.5 -0.5"/><axis xyz="1 0 0"/>
    <limit effort="1" velocity="3"/>
  </joint>
  <joint name="mount" type="fixed">
    <parent link="c"/><child link="tip"/>
    <origin xyz="0.12 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
</robot>
"""


@pytest.fixture
def chain_file(tmp_path: Path) -> Path:
    path = tmp_path / "chain.urdf"
    path.write_text(CHAIN)
    return path


def homogeneous(placement: pin.SE3) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = placement.rotation, placement.translation
    return out


def test_frames_are_pinocchios(chain_file: Path) -> None:
    urdf = UrdfModel(chain_file)
    model = pin.buildModelFromUrdf(str(chain_file))
    data = model.createData()
    rng = np.random.default_rng(3)
    for _ in range(20):
        slide, turn, spin = rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0), rng.uniform(-3, 3)
        q = pin.neutral(model)
        q[model.joints[model.getJointId("slide")].idx_q] = slide
        q[model.joints[model.getJointId("turn")].idx_q] = turn
        spin_q = model.joints[model.getJointId("spin")].idx_q
        q[spin_q : spin_q + 2] = np.cos(spin), np.sin(spin)
        pin.framesForwardKinematics(model, data, q)
        frames = urdf.placements("tip", {"slide": slide, "turn": turn, "spin": spin})
        for name in ("slide", "turn", "spin"):
            expected = homogeneous(data.oMi[model.getJointId(name)])
            np.testing.assert_allclose(frames[name], expected, rtol=0, atol=1e-14)
        tip = homogeneous(data.oMf[model.getFrameId("tip")])
        np.testing.assert_allclose(frames["tip"], tip, rtol=0, atol=1e-14)


def test_limits_and_kinds(chain_file: Path) -> None:
    joints = UrdfModel(chain_file).joints
    assert (joints["slide"].lower, joints["slide"].upper, joints["slide"].velocity) == (-1, 1, 0.5)
    assert (joints["spin"].lower, joints["spin"].upper) == (-np.inf, np.inf)
    assert joints["mount"].velocity == np.inf
    urdf = UrdfModel(chain_file)
    assert (urdf.revolute_axis("turn"), urdf.revolute_axis("spin")) == ("Y", "X")
    with pytest.raises(ParameterError, match="joint slide: expected a revolute joint"):
        urdf.revolute_axis("slide")
    with pytest.raises(ParameterError, match="a link below the model's root"):
        urdf.chain_to("root")


def test_relative_is_the_rigid_inverse() -> None:
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = rotation_rpy(0.3, -0.2, 1.0), [1.0, 2.0, 3.0]
    np.testing.assert_allclose(relative(frame, frame), np.eye(4), atol=1e-15)
    np.testing.assert_allclose(frame @ relative(frame, np.eye(4)), np.eye(4), atol=1e-15)
