"""What Foxglove draws of a robot's messages: the same views live (the viz service) and in
MCAP recordings (the recorder).

Each view is a message in one of Foxglove's well-known schemas (JSON Schema form, JSON
encoding), drawn from one project message; a topic is the message's key and a suffix:

* ``…/state/ee_pose``: ``foxglove.PoseInFrame``, the EE pose s in ``world``;
* ``…/state/tf``: ``foxglove.FrameTransforms``, ``world`` to ``<robot>/base_link``;
* ``…/state/links``: ``foxglove.FrameTransforms``, every joint of the model file, parent link
  to child link, at the state's base pose and θ (:func:`link_transforms`): with the model file
  published on :data:`ROBOT_DESCRIPTION_TOPIC`, Foxglove's 3D panel draws the Fetch;
* ``…/human/pose``: ``foxglove.PoseInFrame``, the human's handle r(t);
* ``…/horizon/poses``: ``foxglove.PosesInFrame``, the reference r(t..t+H) the planner tracks;
* ``…/events/step``: ``cotransport.StepSeries``, per step, the chosen pose's J*, the planning
  time and the step's wall time, as plottable numbers;
* ``…/events/candidates``: ``foxglove.PosesInFrame``, the EE poses of the candidates the
  step event carries, and ``…/events/chosen``: ``foxglove.PoseInFrame``, that of θ̄*;
* ``…/events/log``: ``foxglove.Log``, a run's start, end, failure or cancellation.

Link frames are the model file's link names (its root is ``world``), as Foxglove's URDF layer
names them; so one robot is drawn per view or recording (two robots' links would share the
names). Of a frame of several lanes (an experiment's robots), the first lane is drawn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache
from typing import Any, NamedTuple

import numpy as np

from cotransport.checks import FloatArray
from cotransport.numerics.kinematics import (
    ARM_JOINTS,
    BASE_JOINTS,
    DEFAULT_TORSO_HEIGHT_M,
    MODEL_PATH,
    TORSO_JOINT,
    FetchKinematics,
)
from cotransport.numerics.urdf import UrdfModel
from cotransport.wire.frames import PER_LANE

WORLD_FRAME = "world"
#: Where the model file is published, as Foxglove's URDF layer reads it (a topic of schema
#: ``std_msgs/String``: ``{"data": "<robot ...>"}``; live, also the parameter of that name).
ROBOT_DESCRIPTION_TOPIC = "/robot_description"


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_VECTOR3 = {
    "title": "foxglove.Vector3",
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyz"},
    "required": ["x", "y", "z"],
}
_QUATERNION = {
    "title": "foxglove.Quaternion",
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyzw"},
    "required": ["x", "y", "z", "w"],
}
_POSE = {
    "title": "foxglove.Pose",
    "type": "object",
    "properties": {"position": _VECTOR3, "orientation": _QUATERNION},
    "required": ["position", "orientation"],
}
_FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}
_NUMBER = {"type": "number"}

#: The schemas of the views (JSON Schema form), by their exact names: Foxglove's well-known
#: ones, ROS's ``std_msgs/String`` (the URDF layer's topic), and the step series of our own.
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
        "required": ["timestamp", "frame_id", "pose"],
    },
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame",
        "description": "An array of timestamped poses for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
        },
        "required": ["timestamp", "frame_id", "poses"],
    },
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}},
        "required": ["transforms"],
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    },
    "std_msgs/String": {
        "title": "std_msgs/String",
        "type": "object",
        "properties": {"data": {"type": "string"}},
        "required": ["data"],
    },
    "cotransport.StepSeries": {
        "title": "cotransport.StepSeries",
        "description": "One control step of a run, as numbers to plot",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "step": {"type": "integer", "minimum": 0},
            "cost": _NUMBER,
            "plan_ms": _NUMBER,
            "tick_ms": _NUMBER,
            "candidates": {"type": "integer", "minimum": 0},
            "costs": {"type": "array", "items": _NUMBER},
        },
        "required": ["timestamp", "step", "plan_ms", "tick_ms"],
    },
}

#: Every view of each kind: (topic suffix, schema name); :func:`foxglove_views` gives some.
VIEWS: dict[str, tuple[tuple[str, str], ...]] = {
    "robot_state": (
        ("ee_pose", "foxglove.PoseInFrame"),
        ("tf", "foxglove.FrameTransforms"),
        ("links", "foxglove.FrameTransforms"),
    ),
    "human_observation": (("pose", "foxglove.PoseInFrame"),),
    "reference_horizon": (("poses", "foxglove.PosesInFrame"),),
    "run_event": (
        ("log", "foxglove.Log"),
        ("step", "cotransport.StepSeries"),
        ("chosen", "foxglove.PoseInFrame"),
        ("candidates", "foxglove.PosesInFrame"),
    ),
}

#: foxglove.Log levels (INFO, ERROR) and which run events are logged at which.
LOG_INFO, LOG_ERROR = 2, 4
LOGGED_EVENTS = {"started": LOG_INFO, "finished": LOG_INFO, "cancelled": LOG_INFO}
LOGGED_EVENTS["failed"] = LOG_ERROR


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> dict[str, float]:
    """The unit quaternion (x, y, z, w) of Z-Y-X Euler angles: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


def quaternion_from_matrix(R: FloatArray) -> dict[str, float]:
    """The unit quaternion (x, y, z, w) of a rotation matrix (3, 3), w ≥ 0.

    Shepperd's method: the largest of the four squared components is taken by its square
    root, the others from it, so no branch divides by a small number.
    """
    trace = float(R[0, 0] + R[1, 1] + R[2, 2])
    squares = [1.0 + trace, 1.0 + R[0, 0] - R[1, 1] - R[2, 2]]
    squares += [1.0 - R[0, 0] + R[1, 1] - R[2, 2], 1.0 - R[0, 0] - R[1, 1] + R[2, 2]]
    largest = int(np.argmax(squares))
    s = 2.0 * math.sqrt(max(squares[largest], 0.0))
    if largest == 0:
        q = (R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], s * s / 4)
    elif largest == 1:
        q = (s * s / 4, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[2, 1] - R[1, 2])
    elif largest == 2:
        q = (R[0, 1] + R[1, 0], s * s / 4, R[1, 2] + R[2, 1], R[0, 2] - R[2, 0])
    else:
        q = (R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], s * s / 4, R[1, 0] - R[0, 1])
    x, y, z, w = (float(v) / s for v in q)
    sign = -1.0 if w < 0 else 1.0
    return {"x": sign * x, "y": sign * y, "z": sign * z, "w": sign * w}


def foxglove_time(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def foxglove_pose(pose: Sequence[float]) -> dict[str, Any]:
    """``[x, y, z, roll, pitch, yaw]`` (m, rad) as a ``foxglove.Pose``."""
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": quaternion_from_rpy(roll, pitch, yaw),
    }


@cache
def robot_model() -> UrdfModel:
    return UrdfModel(MODEL_PATH)


@cache
def kinematics() -> FetchKinematics:
    return FetchKinematics()


@cache
def robot_description() -> str:
    """The model file's text: what Foxglove's URDF layer parses (primitive shapes only)."""
    return MODEL_PATH.read_text()


def joint_positions(
    base_xy: Sequence[float] | FloatArray,
    theta: Sequence[float] | FloatArray,
    torso_height_m: float,
) -> dict[str, float]:
    """Every moving joint of the model file at base position ``base_xy`` (m), θ (rad)."""
    x, y = (float(v) for v in base_xy)
    positions = dict(zip(BASE_JOINTS, (x, y, float(theta[0])), strict=True))
    positions[TORSO_JOINT] = torso_height_m
    positions.update(zip(ARM_JOINTS, (float(v) for v in theta[1:]), strict=True))
    return positions


class JointFrame(NamedTuple):
    """A joint's placement, as a FrameTransform needs it: the origin's translation (m) and
    rotation (unit quaternion x, y, z, w), and its unit axis in the joint frame."""

    name: str
    kind: str
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    axis: tuple[float, float, float]
    axis_in_parent: tuple[float, float, float]  # the origin's rotation applied to the axis


@cache
def joint_frames() -> tuple[JointFrame, ...]:
    """Every joint of the model file, read once (a step then costs a few products)."""
    frames = []
    for joint in robot_model().joints.values():
        q = quaternion_from_matrix(joint.origin[:3, :3])
        axis = joint.axis / np.linalg.norm(joint.axis)
        x, y, z = (float(v) for v in joint.origin[:3, 3])
        ax, ay, az = (float(v) for v in axis)
        px, py, pz = (float(v) for v in joint.origin[:3, :3] @ axis)
        rotation = (q["x"], q["y"], q["z"], q["w"])
        frame = JointFrame(joint.name, joint.kind, joint.parent, joint.child, (x, y, z),
                           rotation, (ax, ay, az), (px, py, pz))  # fmt: skip
        frames.append(frame)
    return tuple(frames)


def _product(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> dict[str, float]:
    """The quaternion a ⊗ b (x, y, z, w): rotation b, then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return {
        "x": aw * bx + ax * bw + ay * bz - az * by,
        "y": aw * by - ax * bz + ay * bw + az * bx,
        "z": aw * bz + ax * by - ay * bx + az * bw,
        "w": aw * bw - ax * bx - ay * by - az * bz,
    }


def link_transforms(
    base_xy: Sequence[float] | FloatArray,
    theta: Sequence[float] | FloatArray,
    stamp: dict[str, int],
    torso_height_m: float = DEFAULT_TORSO_HEIGHT_M,
) -> list[dict[str, Any]]:
    """``foxglove.FrameTransform`` of every joint of the model file, parent link to child
    link: the joint's origin, then its motion at the configuration (base, θ in rad): a
    turn about its axis (revolute, continuous) or a shift along it (prismatic)."""
    positions = joint_positions(base_xy, theta, torso_height_m)
    transforms = []
    for joint in joint_frames():
        position = positions.get(joint.name, 0.0)
        x, y, z = joint.translation
        rotation = dict(zip("xyzw", joint.rotation, strict=True))
        if joint.kind == "prismatic":
            px, py, pz = joint.axis_in_parent
            x, y, z = x + position * px, y + position * py, z + position * pz
        elif joint.kind in {"revolute", "continuous"}:
            s, (ax, ay, az) = math.sin(0.5 * position), joint.axis
            turn = (s * ax, s * ay, s * az, math.cos(0.5 * position))
            rotation = _product(joint.rotation, turn)
        transforms.append(
            {
                "timestamp": stamp,
                "parent_frame_id": joint.parent,
                "child_frame_id": joint.child,
                "translation": {"x": x, "y": y, "z": z},
                "rotation": rotation,
            }
        )
    return transforms


View = tuple[str, str, dict[str, Any]]  # (topic suffix, schema name, message)


def foxglove_views(kind: str, message: dict[str, Any]) -> list[View]:
    """The Foxglove messages drawn from one project message (validated, a frame in its JSON
    form): (topic suffix, schema, data)."""
    stamp = foxglove_time(1000 * message["stamp_us"])
    if kind in PER_LANE:
        message = {k: v[0] if isinstance(v, list) else v for k, v in message.items()}
    if kind == "robot_state":
        return _state_views(message, stamp)
    if kind == "human_observation":
        pose = foxglove_pose(message["pose"])
        return [("pose", "foxglove.PoseInFrame", _in_world(stamp, pose=pose))]
    if kind == "reference_horizon":
        poses = [foxglove_pose(p) for p in message["poses"]]
        return [("poses", "foxglove.PosesInFrame", _in_world(stamp, poses=poses))]
    if kind == "run_event":
        return _event_views(message, stamp)
    return []


def _state_views(message: dict[str, Any], stamp: dict[str, int]) -> list[View]:
    x, y = message["base_xy"]
    heading = float(message["theta"][0])
    transform = {
        "timestamp": stamp,
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": f"{message['robot']}/base_link",
        "translation": {"x": float(x), "y": float(y), "z": 0.0},
        "rotation": quaternion_from_rpy(0.0, 0.0, heading),
    }
    ee = _in_world(stamp, pose=foxglove_pose(message["ee_pose"]))
    links = link_transforms(message["base_xy"], message["theta"], stamp)
    return [
        ("ee_pose", "foxglove.PoseInFrame", ee),
        ("tf", "foxglove.FrameTransforms", {"transforms": [transform]}),
        ("links", "foxglove.FrameTransforms", {"transforms": links}),
    ]


def _event_views(message: dict[str, Any], stamp: dict[str, int]) -> list[View]:
    kind = message["kind"]
    if kind in LOGGED_EVENTS:
        text = f"run {message['run_id']} {kind}"
        if "steps" in message:
            text += f" after {message['steps']} steps"
        if "error" in message:
            text += f": {message['error']}"
        log = {"timestamp": stamp, "level": LOGGED_EVENTS[kind], "message": text}
        log |= {"name": f"cotransport/{message['robot']}", "file": "", "line": 0}
        return [("log", "foxglove.Log", log)]
    if kind != "step":
        return []
    series: dict[str, Any] = {
        "timestamp": stamp,
        "step": message["step"],
        "plan_ms": message.get("plan_us", 0.0) / 1000,
        "tick_ms": message["tick_us"] / 1000,
        "candidates": sum(message["sources"].values()),
    }
    if "cost" in message:
        series["cost"] = message["cost"]
    views: list[View] = []
    if "costs" in message:
        series["costs"] = message["costs"]
    if "base_xy" in message and "chosen" in message:
        views += _candidate_views(message, stamp)
    return [("step", "cotransport.StepSeries", series), *views]


def _candidate_views(message: dict[str, Any], stamp: dict[str, int]) -> list[View]:
    """EE poses (world) of the event's candidates and of θ̄*, with the base it planned from."""
    thetas = np.array([message["chosen"], *message.get("candidates", [])])  # (1 + n, 8)
    base = np.broadcast_to(np.array(message["base_xy"]), (len(thetas), 2))
    with np.errstate(all="ignore"):
        poses = kinematics().ee_pose(base, thetas)  # (1 + n, 6)
    drawn = [foxglove_pose(p) for p in poses if np.all(np.isfinite(p))]
    if len(drawn) != len(poses):
        return []  # a pose the kinematics cannot draw (gimbal lock): none of them
    return [
        ("chosen", "foxglove.PoseInFrame", _in_world(stamp, pose=drawn[0])),
        ("candidates", "foxglove.PosesInFrame", _in_world(stamp, poses=drawn[1:])),
    ]


def _in_world(stamp: dict[str, int], **pose: Any) -> dict[str, Any]:
    """A ``PoseInFrame`` (``pose=``) or ``PosesInFrame`` (``poses=``) in the world frame."""
    return {"timestamp": stamp, "frame_id": WORLD_FRAME, **pose}
