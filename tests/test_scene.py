"""What Foxglove draws of the Fetch: the link transforms of every joint, composed as the 3D
panel composes them, put the gripper where the kinematics put the EE."""

from __future__ import annotations

import numpy as np
import pytest

from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.urdf import rotation_rpy
from cotransport.runtime.scene import (
    WORLD_FRAME,
    link_transforms,
    quaternion_from_matrix,
    quaternion_from_rpy,
    robot_model,
)
from stack.helpers import chain_to_world, rotation_quaternion

KIN = FetchKinematics()
STAMP = {"sec": 1, "nsec": 2}


def test_link_transforms_put_the_gripper_at_the_ee_pose() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        base_xy, theta = rng.uniform(-5.0, 5.0, 2), rng.uniform(-3.0, 3.0, 8)
        gripper = chain_to_world("gripper_link", link_transforms(base_xy, theta, STAMP))
        ee = KIN.ee_pose(base_xy, theta)
        assert np.allclose(gripper[:3, 3], ee[:3], atol=1e-12)
        assert np.allclose(gripper[:3, :3], rotation_rpy(*ee[3:]), atol=1e-9)


def test_every_joint_once_in_a_tree_below_world() -> None:
    transforms = link_transforms([0.0, 0.0], np.zeros(8), STAMP)
    children = [t["child_frame_id"] for t in transforms]
    assert sorted(children) == sorted(j.child for j in robot_model().joints.values())
    assert len(set(children)) == len(children)
    for child in children:  # each reaches the root
        assert np.isfinite(chain_to_world(child, transforms)).all()
    assert {t["timestamp"]["sec"] for t in transforms} == {1}
    assert WORLD_FRAME in {t["parent_frame_id"] for t in transforms}


def test_quaternion_of_a_rotation_matrix() -> None:
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform(-np.pi, np.pi, (500, 3)):
        q = quaternion_from_matrix(rotation_rpy(roll, pitch, yaw))
        assert q["w"] >= 0
        assert np.linalg.norm(list(q.values())) == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(rotation_quaternion(q), rotation_rpy(roll, pitch, yaw), atol=1e-12)
    half_turns = [
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
    ]
    for R in half_turns:  # w = 0: the branches that avoid dividing by it
        assert np.allclose(rotation_quaternion(quaternion_from_matrix(R)), R, atol=1e-12)
    assert quaternion_from_rpy(0.0, 0.0, 0.0) == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
