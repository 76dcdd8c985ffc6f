"""The model file's joints, read with the standard library: what the kinematics need of it.

The compiled kernel needs each θ joint's placement and axis, and the limits; both follow from
the joints' ``<origin>``, ``<axis>`` and ``<limit>`` elements by composing rigid transforms
along the chain, as URDF defines them. Reading them here, not through Pinocchio, keeps
Pinocchio out of a pose worker's install; tests hold the result equal to Pinocchio's model of
the same file.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import ParameterError

#: The rotation axes the kernel supports, by their URDF ``<axis>``.
AXES = {(1.0, 0.0, 0.0): "X", (0.0, 1.0, 0.0): "Y", (0.0, 0.0, 1.0): "Z"}


@dataclass(frozen=True)
class Joint:
    """One ``<joint>`` of the file.

    Attributes:
        name, kind, parent, child: As in the file (``kind`` is URDF's ``type``).
        origin: (4, 4) the joint frame in the parent link's frame.
        axis: (3,) in the joint frame.
        lower, upper: Position limits (m or rad); ±inf where the file gives none.
        velocity: Speed limit (m/s or rad/s); inf where the file gives none.
        has_limit: Whether the file gives the joint a ``<limit>`` element.
    """

    name: str
    kind: str
    parent: str
    child: str
    origin: FloatArray
    axis: FloatArray
    lower: float
    upper: float
    velocity: float
    has_limit: bool = True


def rotation_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """URDF's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def relative(frame: FloatArray, other: FloatArray) -> FloatArray:
    """``other`` (4, 4) in ``frame`` (4, 4): frame⁻¹ · other, with the rigid inverse."""
    inverse = np.eye(4)
    inverse[:3, :3] = frame[:3, :3].T
    inverse[:3, 3] = -frame[:3, :3].T @ frame[:3, 3]
    return inverse @ other


def _floats(text: str | None, default: str) -> list[float]:
    return [float(v) for v in (text or default).split()]


def _joint(element: ET.Element) -> Joint:
    name = element.get("name", "")
    origin = element.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0")
    rpy = _floats(origin.get("rpy") if origin is not None else None, "0 0 0")
    transform = np.eye(4)
    transform[:3, :3] = rotation_rpy(*rpy)
    transform[:3, 3] = xyz
    axis = element.find("axis")
    limit = element.find("limit")
    kind = element.get("type", "")
    bounded = kind in {"revolute", "prismatic"} and limit is not None
    lower = float(limit.get("lower", "0")) if bounded and limit is not None else -math.inf
    upper = float(limit.get("upper", "0")) if bounded and limit is not None else math.inf
    velocity = float(limit.get("velocity", "inf")) if limit is not None else math.inf
    parent, child = element.find("parent"), element.find("child")
    if parent is None or child is None:
        raise ParameterError(f"joint {name}", "a <parent> and a <child> link")
    return Joint(
        name=name,
        kind=kind,
        parent=parent.get("link", ""),
        child=child.get("link", ""),
        origin=transform,
        axis=np.array(_floats(axis.get("xyz") if axis is not None else None, "1 0 0")),
        lower=lower,
        upper=upper,
        velocity=velocity,
        has_limit=limit is not None,
    )


class UrdfModel:
    """The joints of a URDF file, by name, and the chain from its root to any link.

    Attributes:
        joints: Every ``<joint>``, by name.
        links: Every ``<link>``'s name.
        cylinders: The radius (m) of each link whose first collision shape is a cylinder
            (a wheel's, where the file models it).
    """

    def __init__(self, path: Path) -> None:
        root = ET.parse(path).getroot()
        self.joints = {j.name: j for j in map(_joint, root.findall("joint"))}
        self._by_child = {j.child: j for j in self.joints.values()}
        self.links = frozenset(link.get("name", "") for link in root.findall("link"))
        self.cylinders: dict[str, float] = {}
        for link in root.findall("link"):
            cylinder = link.find("collision/geometry/cylinder")
            if cylinder is not None and cylinder.get("radius") is not None:
                self.cylinders[link.get("name", "")] = float(cylinder.get("radius", "0"))

    def chain_to(self, link: str) -> list[Joint]:
        """The joints from the root link down to ``link``, in order."""
        chain = []
        while link in self._by_child:
            joint = self._by_child[link]
            chain.append(joint)
            link = joint.parent
        if not chain:
            raise ParameterError("link", "a link below the model's root", link)
        return chain[::-1]

    def placements(self, link: str, positions: dict[str, float]) -> dict[str, FloatArray]:
        """Each joint's frame (4, 4) in the root frame, after its motion, and ``link``'s
        frame (under its own name), with the joints at ``positions`` (0 where absent)."""
        frame = np.eye(4)
        frames: dict[str, FloatArray] = {}
        for joint in self.chain_to(link):
            frame = frame @ joint.origin
            frame = frame @ joint_motion(joint, positions.get(joint.name, 0.0))
            frames[joint.name] = frame
        frames[link] = frame
        return frames

    def revolute_axis(self, name: str) -> str:
        """``"X"``, ``"Y"`` or ``"Z"``: the kernel's joints turn about one axis of their frame.

        Raises:
            ParameterError: Another kind of joint, or an axis other than +x, +y or +z.
        """
        joint = self.joints[name]
        axis = AXES.get(tuple(float(a) for a in joint.axis))  # type: ignore[arg-type]
        if joint.kind not in {"revolute", "continuous"} or axis is None:
            raise ParameterError(
                f"joint {name}", "a revolute joint about x, y or z", f"{joint.kind} {joint.axis}"
            )
        return axis


def joint_motion(joint: Joint, position: float) -> FloatArray:
    """The joint's own motion (4, 4) at ``position``."""
    motion = np.eye(4)
    if joint.kind == "prismatic":
        motion[:3, 3] = position * joint.axis
    elif joint.kind in {"revolute", "continuous"} and position != 0.0:
        x, y, z = joint.axis / np.linalg.norm(joint.axis)
        c, s = math.cos(position), math.sin(position)
        K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        motion[:3, :3] = np.eye(3) + s * K + (1.0 - c) * K @ K  # Rodrigues
    elif joint.kind not in {"fixed", "revolute", "continuous"}:
        raise ParameterError(f"joint {joint.name}", "fixed, prismatic, revolute or continuous")
    return motion
