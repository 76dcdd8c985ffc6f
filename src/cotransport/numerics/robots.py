"""Robot descriptions: one declarative record per robot, from which every dimension follows.

A mobile manipulator is, to the method, a model file, a base that moves in the plane, an arm
chain from its root to a tool frame, and limits. :class:`RobotDescription` names them (in
the manner of example-robot-data's loaders); :func:`load_robot` reads the model file,
checks the record against it and derives the rest (:class:`Robot`): θ = [φ, n arm joints],
u = [base inputs, n arm joint rates] and B(θ) ∈ R^(6×m).

A record with a mistake fails at load with a :class:`ParameterError` that names the field:
an unknown tool frame, a chain that does not reach the base, a joint without limits, a base
type the model's wheels do not fit.

The Fetch (:data:`FETCH`) is the paper's robot; TIAGo (:data:`TIAGO`) comes from
example-robot-data's ``tiago_no_hand.urdf`` (the ``[robots]`` extra).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, fields, replace
from enum import StrEnum
from functools import cache
from importlib.metadata import PackageNotFoundError, distribution
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import MissingExtraError, ParameterError, UnknownNameError
from cotransport.numerics.urdf import Joint, UrdfModel, relative


class BaseType(StrEnum):
    """How the base moves, and so its inputs (the first entries of u)."""

    DIFFERENTIAL = "differential"  # v along the heading (m/s), η (rad/s)
    OMNIDIRECTIONAL = "omnidirectional"  # vx, vy in the base frame (m/s), η (rad/s)


#: The base's inputs, by base type: the first entries of u.
BASE_INPUTS = {
    BaseType.DIFFERENTIAL: ("v", "eta"),
    BaseType.OMNIDIRECTIONAL: ("vx", "vy", "eta"),
}

#: The name of θ's first entry where the model has no joint for the base's heading.
HEADING = "base_heading"

#: Where a ``package:path`` model file lies inside its distribution.
_PACKAGE_ROOTS = {"example-robot-data": "cmeel.prefix/share/example-robot-data"}


@dataclass(frozen=True)
class RobotDescription:
    """What the method needs of a robot, as data.

    Attributes:
        name: The robot's name (``fetch``, ``tiago``).
        model: The URDF: a path, ``cotransport:assets/…`` (the project's own) or
            ``example-robot-data:robots/…`` (that package's, the ``[robots]`` extra).
        base: The base type (:class:`BaseType`).
        base_link: The link the base carries: θ's heading φ turns it about its z axis.
        arm_root: The link the arm chain starts from.
        tool_frame: The end-effector frame (a link) the arm chain ends at.
        held: Joints held fixed and their positions (m or rad): every movable joint between
            ``base_link`` and ``arm_root``, and any in the arm left out of θ.
        torso_joint: The held joint whose position is the configurable torso height.
        planar_joints: The model's own x, y and yaw joints of the base, above
            ``base_link``; None where the model starts at the base (its motion is added).
        wheels: The model's wheel joints (differential: left, right); empty where the model
            has none, and then ``wheel_radius_m`` and ``track_m`` are given.
        wheel_radius_m: The wheels' radius (m); None: the wheel links' collision cylinder.
        track_m: The distance between the drive wheels (m); None: from the wheel joints.
        wheel_speed_rad_s: A wheel's largest speed (rad/s); None: the wheel joint's limit.
        base_speed: The base inputs' speed limits (m/s, rad/s) where the model has no
            planar joints; None: the wheels' (v ≤ ω·r, η ≤ 2·ω·r / track).
        speed_caps: (m,) the controllers' speed caps of u, beside the model's; None: none.
        acceleration: (m,) largest change per second of each entry of u; None: none.
        latency_steps: Control periods between a command and its effect on the robot.
        lag_s: Time constant of the velocity's first-order lag (s).
        carry_posture: θ at the start of a trial (n + 1 values).
        namespace: The robot's default namespace on the bus.
    """

    name: str
    model: str
    base: BaseType
    base_link: str
    arm_root: str
    tool_frame: str
    carry_posture: tuple[float, ...]
    namespace: str
    held: tuple[tuple[str, float], ...] = ()
    torso_joint: str | None = None
    planar_joints: tuple[str, str, str] | None = None
    wheels: tuple[str, ...] = ()
    wheel_radius_m: float | None = None
    track_m: float | None = None
    wheel_speed_rad_s: float | None = None
    base_speed: tuple[float, ...] | None = None
    speed_caps: tuple[float, ...] | None = None
    acceleration: tuple[float, ...] | None = None
    latency_steps: int = 0
    lag_s: float = 0.0

    def with_held(self, joint: str, position: float) -> RobotDescription:
        """The same robot with ``joint`` held at ``position`` (the torso at another height)."""
        held = (*tuple((n, p) for n, p in self.held if n != joint), (joint, position))
        return replace(self, held=held)


@dataclass(frozen=True, eq=False)
class Robot:
    """A description checked against its model file, with everything that follows from it.

    Attributes:
        description: The record.
        model_path: The model file.
        urdf: Its joints and links.
        arm_joints: The arm joints of θ, from ``arm_root`` to ``tool_frame``.
        theta_joints: θ's joints: the heading (the model's yaw joint or :data:`HEADING`),
            then the arm.
        held: The held joints' positions, by name.
        wheel_radius_m, track_m: The wheels' radius and track (m); None where not known.
        wheel_speed_m_s: A wheel's largest rim speed (m/s); None where not known.
        base_speed: The base inputs' speed limits, as in ``u``.
        base_frame: (4, 4) ``base_link`` in the model's root frame, the joints at rest.
    """

    description: RobotDescription
    model_path: Path
    urdf: UrdfModel
    arm_joints: tuple[str, ...]
    theta_joints: tuple[str, ...]
    held: dict[str, float]
    wheel_radius_m: float | None
    track_m: float | None
    wheel_speed_m_s: float | None
    base_speed: tuple[float, ...]
    base_frame: FloatArray

    @property
    def name(self) -> str:
        return self.description.name

    @property
    def base_inputs(self) -> tuple[str, ...]:
        return BASE_INPUTS[self.description.base]

    @property
    def n_theta(self) -> int:
        """1 + n: the heading and the arm joints."""
        return len(self.theta_joints)

    @property
    def n_input(self) -> int:
        """m: the base's inputs and the arm joint rates."""
        return len(self.base_inputs) + len(self.arm_joints)

    @property
    def input_names(self) -> tuple[str, ...]:
        return (*self.base_inputs, *self.arm_joints)


def model_file(model: str) -> Path:
    """The path of a description's ``model`` (see :class:`RobotDescription`).

    Raises:
        MissingExtraError: The package that holds the file is not installed.
        ParameterError: No such file.
    """
    package, _, inside = model.partition(":")
    if inside and package == "cotransport":
        path = Path(str(files("cotransport") / inside))
    elif inside and package in _PACKAGE_ROOTS:
        try:
            located = distribution(package).locate_file(f"{_PACKAGE_ROOTS[package]}/{inside}")
        except PackageNotFoundError as exc:
            raise MissingExtraError("robot models", "robots", package) from exc
        path = Path(str(located))
    else:
        path = Path(model)
    if not path.is_file():
        raise ParameterError("model", "a URDF file", model)
    return path


def _names(names: object, limit: int = 12) -> str:
    listed = sorted(str(n) for n in names)  # type: ignore[attr-defined]
    more = f", … ({len(listed)} in all)" if len(listed) > limit else ""
    return ", ".join(listed[:limit]) + more


def _check_length(values: tuple[float, ...] | None, field: str, n: int, what: str) -> None:
    if values is None:
        return
    if len(values) != n or not all(math.isfinite(v) and v > 0 for v in values):
        raise ParameterError(field, f"{n} positive values ({what})", values)


@cache
def load_robot(description: RobotDescription) -> Robot:
    """Read ``description``'s model file, check the record against it, derive the rest.

    Raises:
        ParameterError: A field the model file contradicts; the error names the field.
        MissingExtraError: The model comes from a package that is not installed.
    """
    d = description
    path = model_file(d.model)
    urdf = UrdfModel(path)
    if d.tool_frame not in urdf.links:
        raise ParameterError(
            "tool_frame", f"a link of {path.name}: {_names(urdf.links)}", d.tool_frame
        )
    chain = urdf.chain_to(d.tool_frame)  # root → tool
    links = [chain[0].parent, *(j.child for j in chain)]
    for field, link in (("base_link", d.base_link), ("arm_root", d.arm_root)):
        if link not in links:
            raise ParameterError(
                field, f"a link on the chain from the model's root to {d.tool_frame}: "
                f"{', '.join(links)}", link,
            )  # fmt: skip
    base_at, root_at = links.index(d.base_link), links.index(d.arm_root)
    if root_at < base_at:
        raise ParameterError("arm_root", f"a link at or below base_link {d.base_link}", d.arm_root)
    above, between, arm = chain[:base_at], chain[base_at:root_at], chain[root_at:]
    held = dict(d.held)
    for name, position in held.items():
        joint = urdf.joints.get(name)
        if joint is None:
            raise ParameterError("held", f"joints of {path.name}: {_names(urdf.joints)}", name)
        if not (math.isfinite(position) and joint.lower <= position <= joint.upper):
            raise ParameterError(
                f"held.{name}", f"a position in [{joint.lower}, {joint.upper}]", position
            )
    if d.torso_joint is not None and d.torso_joint not in held:
        raise ParameterError("torso_joint", "one of the held joints", d.torso_joint)
    _check_planar(d, above)
    for joint in between:
        if joint.kind != "fixed" and joint.name not in held:
            raise ParameterError(
                "held", f"a position for {joint.name}, a {joint.kind} joint between "
                f"base_link {d.base_link} and arm_root {d.arm_root}",
            )  # fmt: skip
    arm_joints = tuple(j.name for j in arm if j.kind != "fixed" and j.name not in held)
    for name in arm_joints:
        _check_arm_joint(urdf.joints[name])
        urdf.revolute_axis(name)  # the kernel's joints turn about x, y or z
    heading = d.planar_joints[2] if d.planar_joints is not None else HEADING
    theta_joints = (heading, *arm_joints)
    n_input = len(BASE_INPUTS[d.base]) + len(arm_joints)
    if len(d.carry_posture) != len(theta_joints):
        raise ParameterError(
            "carry_posture", f"{len(theta_joints)} values (θ: {', '.join(theta_joints)})",
            len(d.carry_posture),
        )  # fmt: skip
    for name, value in zip(arm_joints, d.carry_posture[1:], strict=True):
        joint = urdf.joints[name]
        if not joint.lower < value < joint.upper:
            raise ParameterError(
                "carry_posture", f"{name} inside ({joint.lower}, {joint.upper})", value
            )
    _check_length(d.speed_caps, "speed_caps", n_input, "m/s, rad/s, as u")
    _check_length(d.acceleration, "acceleration", n_input, "m/s², rad/s², as u")
    _check_length(d.base_speed, "base_speed", len(BASE_INPUTS[d.base]), "as the base inputs")
    base_frame = urdf.placements(d.base_link, held)[d.base_link] if above else np.eye(4)
    radius, track, wheel_speed = _wheels(d, urdf, base_frame)
    rim = None if wheel_speed is None or radius is None else wheel_speed * radius
    return Robot(
        description=d,
        model_path=path,
        urdf=urdf,
        arm_joints=arm_joints,
        theta_joints=theta_joints,
        held=held,
        wheel_radius_m=radius,
        track_m=track,
        wheel_speed_m_s=rim,
        base_speed=_base_speed(d, urdf, rim, track),
        base_frame=base_frame,
    )


def _check_planar(d: RobotDescription, above: list[Joint]) -> None:
    if d.planar_joints is None:
        moving = [j.name for j in above if j.kind != "fixed"]
        if moving:
            raise ParameterError(
                "planar_joints", f"the model's x, y, yaw joints above base_link {d.base_link}",
                ", ".join(moving),
            )  # fmt: skip
        return
    kinds = [(j.name, j.kind, tuple(j.axis)) for j in above[-3:]]
    expected = [
        (d.planar_joints[0], "prismatic", (1.0, 0.0, 0.0)),
        (d.planar_joints[1], "prismatic", (0.0, 1.0, 0.0)),
        (d.planar_joints[2], "continuous", (0.0, 0.0, 1.0)),
    ]
    if kinds != expected or any(j.kind != "fixed" for j in above[:-3]):
        raise ParameterError(
            "planar_joints", f"prismatic x, prismatic y and continuous z joints just above "
            f"base_link {d.base_link}", [j.name for j in above],
        )  # fmt: skip


def _check_arm_joint(joint: Joint) -> None:
    bounded = joint.kind != "revolute" or (
        math.isfinite(joint.lower) and math.isfinite(joint.upper) and joint.lower < joint.upper
    )
    if not joint.has_limit or not math.isfinite(joint.velocity) or not bounded:
        raise ParameterError(
            f"arm joint {joint.name}", "a <limit> with its velocity (and lower < upper for a "
            "revolute joint) in the model file", "none" if not joint.has_limit else joint.velocity,
        )  # fmt: skip


def _wheels(
    d: RobotDescription, urdf: UrdfModel, base_frame: FloatArray
) -> tuple[float | None, float | None, float | None]:
    """Radius, track and wheel speed: the record's where it gives them, else the model's."""
    if not d.wheels:
        return d.wheel_radius_m, d.track_m, d.wheel_speed_rad_s
    for name in d.wheels:
        if name not in urdf.joints or urdf.joints[name].kind != "continuous":
            raise ParameterError("wheels", "continuous joints of the model (the wheels)", name)
    steered = [_steering(urdf, name, d.base_link) for name in d.wheels]
    if d.base is BaseType.DIFFERENTIAL and (len(d.wheels) != 2 or any(steered)):
        raise ParameterError(
            "base", "a base type the model's wheels fit: a differential base drives two "
            "unsteered wheels", f"{d.base} with wheels {', '.join(d.wheels)}",
        )  # fmt: skip
    if d.base is BaseType.OMNIDIRECTIONAL and not all(steered):
        raise ParameterError(
            "base", "a base type the model's wheels fit: an omnidirectional base needs "
            "steered (caster) wheels", f"{d.base} with unsteered wheels {', '.join(d.wheels)}",
        )  # fmt: skip
    frames = {n: relative(base_frame, _frame(urdf, n)) for n in d.wheels}
    track = d.track_m
    if d.base is BaseType.DIFFERENTIAL and track is None:
        left, right = (frames[n] for n in d.wheels)
        axes = [
            f[:3, :3] @ urdf.joints[n].axis for n, f in zip(d.wheels, (left, right), strict=True)
        ]
        lateral = all(abs(a[0]) < 1e-9 and abs(a[2]) < 1e-9 for a in axes)
        if not lateral or abs(left[1, 3] + right[1, 3]) > 1e-9 or left[1, 3] <= 0:
            raise ParameterError(
                "wheels", "left then right wheel, turning about the base's y axis at ±track/2",
                d.wheels,
            )  # fmt: skip
        track = float(left[1, 3] - right[1, 3])
    radius = d.wheel_radius_m
    if radius is None:
        radii = {urdf.cylinders.get(urdf.joints[n].child) for n in d.wheels}
        if None in radii or len(radii) != 1:
            raise ParameterError(
                "wheel_radius_m", "the wheels' radius (the model's wheel links have no common "
                "collision cylinder)",
            )  # fmt: skip
        radius = radii.pop()
    speed = d.wheel_speed_rad_s
    if speed is None:
        speed = min(urdf.joints[n].velocity for n in d.wheels)
    return radius, track, speed if math.isfinite(speed) else None


def _steering(urdf: UrdfModel, wheel: str, base_link: str) -> bool:
    """Whether a movable joint other than the wheel lies between ``base_link`` and it."""
    for joint in reversed(urdf.chain_to(urdf.joints[wheel].child)[:-1]):
        if joint.child == base_link:
            return False
        if joint.kind != "fixed":
            return True
    return False


def _frame(urdf: UrdfModel, joint: str) -> FloatArray:
    return urdf.placements(urdf.joints[joint].child, {})[joint]


def _base_speed(
    d: RobotDescription, urdf: UrdfModel, rim: float | None, track: float | None
) -> tuple[float, ...]:
    if d.planar_joints is not None:
        x, y, yaw = (urdf.joints[n].velocity for n in d.planar_joints)
        return (x, yaw) if d.base is BaseType.DIFFERENTIAL else (x, y, yaw)
    if d.base_speed is not None:
        return d.base_speed
    if rim is None or track is None:
        raise ParameterError(
            "base_speed", "the base's speed limits (the model has no planar joints, and the "
            "wheels' speed or track is not known)",
        )  # fmt: skip
    if d.base is BaseType.DIFFERENTIAL:
        return (rim, 2.0 * rim / track)
    return (rim, rim, 2.0 * rim / track)


#: The Fetch (fetch_ros, robot_controllers): the project's own model file, the torso at 0.2 m
#: (of its 0-0.386 m).
#: Its wheels are not in the model: radius 0.0605 m, track 0.37476 m, 17.4 rad/s. Speed caps
#: and accelerations are the base controller's and MoveIt's (upperarm and forearm roll:
#: 1.571 rad/s, 1.5 rad/s², MoveIt's defaults); one period of latency and a 50 ms lag
#: (assumed, not measured).
FETCH = RobotDescription(
    name="fetch",
    model="cotransport:assets/fetch.urdf",
    base=BaseType.DIFFERENTIAL,
    base_link="base_link",
    arm_root="torso_lift_link",
    tool_frame="gripper_link",
    # heading 0, elbow bent, gripper level and 0.92 m ahead of the base at 0.91 m height
    # (torso 0.2 m). Planar, so roll = pitch = yaw = 0 exactly, and away from joint limits
    # and singularities (smallest singular value of J about 0.2).
    carry_posture=(0.0, 0.0, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0),
    namespace="fetch0",
    held=(("torso_lift_joint", 0.2),),  # mid-travel of the lift
    torso_joint="torso_lift_joint",
    planar_joints=("base_x_joint", "base_y_joint", "base_yaw_joint"),
    wheel_radius_m=0.0605,
    track_m=0.37476,
    wheel_speed_rad_s=17.4,
    speed_caps=(1.0, 4.5, 1.256, 1.0, 1.571, 1.5, 1.571, 2.26, 2.26),
    acceleration=(0.75, 3.0, 1.5, 1.0, 1.5, 1.5, 1.5, 2.5, 2.5),
    latency_steps=1,
    lag_s=0.05,
)

#: PAL's TIAGo, from example-robot-data's ``tiago_no_hand.urdf`` (the ``[robots]`` extra):
#: the torso lift held at 0.15 m (of 0 to 0.35 m), the tool frame ``arm_tool_link`` (the
#: flange the hand mounts on). Wheels from the model: radius 0.0985 m, track 0.4044 m,
#: 10.15 rad/s (a rim speed of 1.0 m/s), so v ≤ 1.0 m/s and η ≤ 4.95 rad/s.
TIAGO = RobotDescription(
    name="tiago",
    model="example-robot-data:robots/tiago_description/robots/tiago_no_hand.urdf",
    base=BaseType.DIFFERENTIAL,
    base_link="base_footprint",
    arm_root="torso_lift_link",
    tool_frame="arm_tool_link",
    # heading 0, the elbow bent, the flange level (roll, pitch, yaw 0 to 1e-15) and ahead
    # of the base (0.73 m, y = 0) at 0.91 m height, as the Fetch's; every joint at least
    # 0.57 rad from its limits, smallest singular value of J 0.18. Found by least squares
    # (level, ahead, joints near mid-range) then projected onto level exactly.
    carry_posture=(
        0.0,
        0.9234133890336182,
        0.1582170259635794,
        -1.553679949107377,
        1.4884590514877305,
        -1.4151985056516863,
        -0.8394161946563838,
        0.0052217433444878975,
    ),
    namespace="tiago0",
    held=(("torso_lift_joint", 0.15),),
    torso_joint="torso_lift_joint",
    wheels=("wheel_left_joint", "wheel_right_joint"),
)

#: Willow Garage's PR2, from example-robot-data's ``pr2.urdf`` (the ``[robots]`` extra): an
#: omnidirectional base (u = [vx, vy, η, 7 arm rates] ∈ R¹⁰), the right arm to
#: ``r_gripper_tool_frame``, the torso held at 0.15 m (of 0 to 0.31 m) and the left arm
#: held up and away from the body. The model's casters are fixed joints, so the base's
#: speed limits are the record's (1.0 m/s, 1.0 m/s, 1.0 rad/s; assumed, not measured).
PR2 = RobotDescription(
    name="pr2",
    model="example-robot-data:robots/pr2_description/urdf/pr2.urdf",
    base=BaseType.OMNIDIRECTIONAL,
    base_link="base_footprint",
    arm_root="torso_lift_link",
    tool_frame="r_gripper_tool_frame",
    # heading 0, the gripper level (to 1e-15) and ahead of the base (0.71 m, y = 0) at
    # 0.98 m height, every bounded joint at least 0.78 rad from its limits, smallest singular
    # value of J 0.25; found as TIAGo's.
    carry_posture=(
        0.0,
        -0.16538193450326671,
        0.2571041468894322,
        -1.0708561931410692,
        -1.5149230631897357,
        2.992132503919546,
        -1.2476293679653352,
        -2.063701715734353,
    ),
    namespace="pr20",
    held=(
        ("torso_lift_joint", 0.15),
        ("l_shoulder_pan_joint", 1.5),
        ("l_shoulder_lift_joint", 0.0),
        ("l_upper_arm_roll_joint", 1.5),
        ("l_elbow_flex_joint", -2.0),
    ),
    torso_joint="torso_lift_joint",
    base_speed=(1.0, 1.0, 1.0),
)

#: The robots that come with the project, by name.
ROBOTS = {d.name: d for d in (FETCH, TIAGO, PR2)}


def robot(name: str) -> RobotDescription:
    """A robot of :data:`ROBOTS` by name, or a description file (``*.toml``, see
    :func:`description_from_file`).

    Raises:
        UnknownNameError: Neither one of them nor a ``.toml`` file.
        ParameterError: A file whose description is not well formed (the field named).
    """
    if name in ROBOTS:
        return ROBOTS[name]
    if name.endswith(".toml") and Path(name).is_file():
        return description_from_file(Path(name))
    raise UnknownNameError("robot", name, [*ROBOTS, "FILE.toml"])


#: The fields a description file may hold, and which are tuples of numbers or names.
_FIELDS = {f.name: f for f in fields(RobotDescription)}
_REQUIRED = [n for n, f in _FIELDS.items() if f.default is MISSING]
_TUPLES = {
    "carry_posture", "planar_joints", "wheels", "base_speed", "speed_caps", "acceleration"
}  # fmt: skip


def description_from_file(path: Path) -> RobotDescription:
    """A description from a TOML file: the fields of :class:`RobotDescription` as keys,
    ``held`` a table of joint = position, ``model`` a path relative to the file (or
    ``package:path``). The description is checked against its model by :func:`load_robot`.

    Raises:
        ParameterError: A key that is no field, a field left out, a value of the wrong kind;
            the error names the field.
    """
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError("robot", "a readable TOML file", f"{path}: {exc}") from exc
    for key in data:
        if key not in _FIELDS:
            raise ParameterError(key, f"a field of a robot description: {', '.join(_FIELDS)}")
    for key in _REQUIRED:
        if key not in data:
            raise ParameterError(key, "a value (the field is required)")
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key == "held":
            if not isinstance(value, dict):
                raise ParameterError("held", "a table of joint = position", value)
            value = tuple((str(n), _number(f"held.{n}", p)) for n, p in value.items())
        elif key in _TUPLES:
            if not isinstance(value, list):
                raise ParameterError(key, "a list", value)
            numbers = key not in {"planar_joints", "wheels"}
            value = tuple(_number(key, v) if numbers else str(v) for v in value)
        elif key == "base":
            if value not in set(BaseType):
                raise UnknownNameError("base", str(value), [b.value for b in BaseType])
            value = BaseType(value)
        elif key in {"wheel_radius_m", "track_m", "wheel_speed_rad_s", "lag_s"}:
            value = _number(key, value)
        elif key == "latency_steps":
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ParameterError(key, "a whole number >= 0", value)
        elif not isinstance(value, str):
            raise ParameterError(key, "a string", value)
        values[key] = value
    model = values["model"]
    package, _, inside = model.partition(":")
    if not (inside and (package == "cotransport" or package in _PACKAGE_ROOTS)):
        values["model"] = str((path.parent / model).resolve())
    return RobotDescription(**values)


def _number(field: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(field, "a number", value)
    return float(value)


#: The Fetch, loaded: the module-level dimensions of the code (N_THETA, N_INPUT) are its.
FETCH_ROBOT = load_robot(FETCH)
