"""The human's handle from a tracker: calibrated into the robot's frame, checked, kept fresh.

A motion-capture or marker tracker publishes the handle's pose in its own frame (ROS 1
``geometry_msgs/PoseStamped`` on the robot, the ``handle_pose`` message on Zenoh in the
sim). :class:`HandleTracker` takes each pose as it arrives, refuses and counts what a person
cannot have done (a pose from another frame, a non-finite one or one whose quaternion is not
a unit one, one stamped no later than the last, a jump faster than a person moves the
handle) and what another publisher says, and gives the robot side the latest accepted pose
when a step is published, or :class:`HandleLostError` when none came for ``stale_s`` or a
second publisher spoke.

Frames: the tracker's poses ``h`` are mapped into the robot's fixed frame (its odometry
frame on the Fetch, the world in the sim) by the calibration, ``r = T · h · O``:
``T`` (``tracker_to_odom``) places the tracker's frame, ``O`` (``handle_to_ee``) is where
the robot's gripper is in the handle's frame when both hold the object (identity when the
tracked body is the gripper's end of the object). The robot side then expresses ``r`` in
the run's world frame. ``services/fetch_bridge/README.md`` ("A tracked human") gives the
procedure that measures both.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError, ParameterError
from cotransport.numerics.human import MAX_SPEED_MPS, MAX_TURN_RADPS, NOISE_M, NOISE_RAD
from cotransport.numerics.urdf import relative, rotation_rpy
from cotransport.runtime.scene import quaternion_from_matrix

#: Staleness limit (s): three control periods without a pose stop the robot.
STALE_S = 0.3
#: Refusals are logged at most this often (s): a tracker at 100 Hz in the wrong frame
#: must not flood the log.
REPORT_EVERY_S = 1.0


class HandleLostError(CotransportError):
    """No usable handle pose: the robot must stop."""


def pose_matrix(position: Sequence[float], quaternion_xyzw: Sequence[float]) -> FloatArray:
    """(4, 4) rigid transform of a position (m) and a unit quaternion (x, y, z, w).

    Raises:
        ParameterError: not finite, or the quaternion's norm is far from 1.
    """
    p = np.asarray(position, dtype=np.float64)
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    finite = np.all(np.isfinite(p)) and np.all(np.isfinite(q))
    if p.shape != (3,) or q.shape != (4,) or not finite:
        raise ParameterError("pose", "a finite position (3) and quaternion (4)", [*p, *q])
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:  # trackers send unit quaternions, up to float32 rounding
        raise ParameterError("quaternion", "a unit quaternion (x, y, z, w)", q.tolist())
    x, y, z, w = q / norm
    matrix = np.eye(4)
    matrix[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    matrix[:3, 3] = p
    return matrix


def matrix_of_pose(pose: FloatArray) -> FloatArray:
    """(4, 4) of a pose [x, y, z, roll, pitch, yaw] (Z-Y-X, the project's convention)."""
    matrix = np.eye(4)
    matrix[:3, :3] = rotation_rpy(float(pose[3]), float(pose[4]), float(pose[5]))
    matrix[:3, 3] = pose[:3]
    return matrix


def pose_of_matrix(matrix: FloatArray) -> FloatArray:
    """The pose [x, y, z, roll, pitch, yaw] (6,) of a rigid transform (4, 4)."""
    R = matrix[:3, :3]
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([*matrix[:3, 3], roll, pitch, yaw])


def rotation_angle(a: FloatArray, b: FloatArray) -> float:
    """The angle (rad) of the rotation between two rigid transforms (4, 4)."""
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


def _transform_of(entry: Any, name: str) -> FloatArray:
    if entry is None:
        return np.eye(4)
    form = '{"xyz": [x, y, z], "quat_xyzw": [x, y, z, w]} of numbers'
    if not isinstance(entry, dict) or set(entry) != {"xyz", "quat_xyzw"}:
        raise ParameterError(name, form, entry)
    try:
        return pose_matrix(entry["xyz"], entry["quat_xyzw"])
    except (TypeError, ValueError) as exc:  # strings, objects: not numbers
        raise ParameterError(name, form, f"{entry} ({exc})") from None


def _entry_of(matrix: FloatArray) -> dict[str, list[float]]:
    q = quaternion_from_matrix(matrix[:3, :3])
    return {"xyz": [float(v) for v in matrix[:3, 3]], "quat_xyzw": [q[k] for k in "xyzw"]}


@dataclass(frozen=True)
class Calibration:
    """Where the tracker's frame and the tracked handle are, for the robot.

    Attributes:
        frame: the frame id the tracker's poses must carry (``header.frame_id``).
        tracker_to_odom: (4, 4) T, the tracker's frame in the robot's fixed frame.
        handle_to_ee: (4, 4) O, the gripper's pose in the handle's frame.
    """

    frame: str = "world"
    tracker_to_odom: FloatArray = field(default_factory=lambda: np.eye(4))
    handle_to_ee: FloatArray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        if not (isinstance(self.frame, str) and 0 < len(self.frame) <= 256):
            raise ParameterError("frame", "a frame id of 1 to 256 characters", self.frame)
        for name in ("tracker_to_odom", "handle_to_ee"):
            matrix = np.asarray(getattr(self, name), dtype=np.float64)
            rigid = (
                matrix.shape == (4, 4)
                and bool(np.all(np.isfinite(matrix)))
                and np.allclose(matrix[:3, :3].T @ matrix[:3, :3], np.eye(3), atol=1e-6)
                and np.allclose(matrix[3], [0, 0, 0, 1])
            )
            if not rigid:
                raise ParameterError(name, "a rigid transform (4, 4)", matrix.tolist())

    @classmethod
    def load(cls, path: Path) -> Calibration:
        """Read a calibration file: ``{"frame", "tracker_to_odom", "handle_to_ee"}``, each
        transform ``{"xyz": [m], "quat_xyzw": [...]}`` (missing: identity).

        Raises:
            ParameterError: unreadable, or not such an object.
        """
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ParameterError("calibration", f"a JSON file ({exc})", str(path)) from None
        known = {"frame", "tracker_to_odom", "handle_to_ee"}
        if not isinstance(data, dict) or not set(data) <= known:
            raise ParameterError("calibration", f"an object with {sorted(known)}", data)
        return cls(
            frame=data.get("frame", "world"),
            tracker_to_odom=_transform_of(data.get("tracker_to_odom"), "tracker_to_odom"),
            handle_to_ee=_transform_of(data.get("handle_to_ee"), "handle_to_ee"),
        )

    def to_json(self) -> str:
        return json.dumps(
            {
                "frame": self.frame,
                "tracker_to_odom": _entry_of(self.tracker_to_odom),
                "handle_to_ee": _entry_of(self.handle_to_ee),
            },
            indent=2,
        )

    def handle_in_odom(self, handle: FloatArray) -> FloatArray:
        """r = T · h · O (4, 4): where the gripper should be, for the handle at ``h``."""
        return self.tracker_to_odom @ handle @ self.handle_to_ee

    @staticmethod
    def placing_tracker(gripper_in_odom: FloatArray, handle: FloatArray) -> FloatArray:
        """T from the gripper touching the tracked body (so there, gripper = handle):
        T = s · h⁻¹."""
        return gripper_in_odom @ relative(handle, np.eye(4))

    def placing_handle(self, gripper_in_odom: FloatArray, handle: FloatArray) -> FloatArray:
        """O from both holding the object, with T known: O = h⁻¹ · T⁻¹ · s."""
        return relative(self.tracker_to_odom @ handle, gripper_in_odom)


@dataclass(frozen=True)
class TrackerLimits:
    """What the tracker must keep to (defaults: the module's constants)."""

    stale_s: float = STALE_S
    max_speed_mps: float = MAX_SPEED_MPS
    max_turn_radps: float = MAX_TURN_RADPS
    noise_m: float = NOISE_M
    noise_rad: float = NOISE_RAD

    def __post_init__(self) -> None:
        for name in ("stale_s", "max_speed_mps", "max_turn_radps", "noise_m", "noise_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(name, "a positive number", value)


class HandleTracker:
    """The latest accepted handle pose (thread-safe: poses arrive on the tracker's thread).

    One source speaks for the handle: the tracker binds to the first publisher it hears
    (``source``, a ROS caller id) and refuses the others; a second one heard within
    ``stale_s`` of the first is a conflict, and :meth:`handle` raises until it has been
    quiet for ``stale_s``: with two publishers nobody knows which is the person, and one
    that moves slower than a person could otherwise take the handle over. After the bound
    source has been quiet for ``stale_s`` (the robot has stopped), a new one may bind. A
    pose must be stamped later than the last accepted one of its source (a replayed or
    frozen message is refused).

    Args:
        calibration: the tracker's frame and the handle's offset.
        limits: staleness and the fastest plausible motion.
        clock: monotonic seconds; ages are measured on the receiver's clock, never from the
            tracker's stamps (its clock need not agree with ours).
    """

    def __init__(
        self,
        calibration: Calibration | None = None,
        limits: TrackerLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.calibration = calibration or Calibration()
        self.limits = limits or TrackerLimits()
        self.counts: Counter[str] = Counter()
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: tuple[FloatArray, float] | None = None  # r in odom (4, 4), received_s
        self._source = ""  # the publisher bound to
        self._heard_s = -math.inf  # when the bound source last spoke (accepted or not)
        self._stamp = -math.inf  # the bound source's last accepted stamp (s)
        self._conflict: tuple[str, float] | None = None  # another source, when last heard
        self._reported_s = -math.inf

    def offer(
        self,
        frame: str,
        position: Sequence[float],
        quaternion_xyzw: Sequence[float],
        source: str = "",
        stamp_s: float | None = None,
    ) -> str:
        """Take one tracker pose from ``source`` stamped ``stamp_s`` (the tracker's clock);
        returns why it was refused ("" when accepted)."""
        now = self._clock()
        refusal = ("", "")
        if frame != self.calibration.frame:
            refusal = ("wrong_frame", f"frame {frame[:64]!r}, not {self.calibration.frame!r}")
        else:
            try:
                r = self.calibration.handle_in_odom(pose_matrix(position, quaternion_xyzw))
            except ParameterError as exc:
                refusal = ("not_unit" if exc.name == "quaternion" else "non_finite", str(exc))
        with self._lock:
            if now - self._heard_s > self.limits.stale_s:  # the bound source is gone
                self._source, self._stamp = source, -math.inf
            if source != self._source:
                self._conflict = (source, now)
                refusal = ("other_source", f"{source[:64]!r}, bound to {self._source[:64]!r}")
            else:
                self._heard_s = now
                if not refusal[0] and stamp_s is not None and not stamp_s > self._stamp:
                    refusal = ("old_stamp", f"stamped {stamp_s:.6f}, not after {self._stamp:.6f}")
            if not refusal[0] and self._latest is not None:
                refusal = self._implausible(r, now)
            if refusal[0]:
                self.counts[refusal[0]] += 1
                return f"{refusal[0].replace('_', ' ')}: {refusal[1]}"
            self._latest = (r, now)
            if stamp_s is not None:
                self._stamp = stamp_s
            self.counts["accepted"] += 1
        return ""

    def _implausible(self, r: FloatArray, now: float) -> tuple[str, str]:
        """(holds _lock) Why ``r`` is not a move a person makes from the last pose."""
        assert self._latest is not None
        last, received_s = self._latest
        dt = max(now - received_s, 0.0)
        moved = float(np.linalg.norm(r[:3, 3] - last[:3, 3]))
        turned = rotation_angle(last, r)
        if moved > self.limits.max_speed_mps * dt + self.limits.noise_m:
            return ("jump", f"moved {moved:.3f} m in {dt:.3f} s")
        if turned > self.limits.max_turn_radps * dt + self.limits.noise_rad:
            return ("jump", f"turned {turned:.3f} rad in {dt:.3f} s")
        return ("", "")

    def report(self, log: logging.Logger, robot: str, refused: str) -> None:
        """Log a refusal, at most once per :data:`REPORT_EVERY_S` (with the counts)."""
        now = self._clock()
        if refused and now - self._reported_s >= REPORT_EVERY_S:
            self._reported_s = now
            log.warning("robot %s: handle pose refused: %s (%s)", robot, refused, self.summary())

    def silence_s(self) -> float:
        """Time since the last accepted pose (inf before the first)."""
        with self._lock:
            return math.inf if self._latest is None else self._clock() - self._latest[1]

    def handle(self) -> FloatArray:
        """r (4, 4) in the robot's fixed frame, from a pose at most ``stale_s`` old.

        Raises:
            HandleLostError: no pose yet, the last one is too old, or a second source spoke
                within ``stale_s``.
        """
        with self._lock:
            latest, conflict, source = self._latest, self._conflict, self._source
            now = self._clock()
        if conflict is not None and now - conflict[1] <= self.limits.stale_s:
            raise HandleLostError(
                f"tracker: two sources publish the handle ({source[:64]!r} and "
                f"{conflict[0][:64]!r}): which one is the person is not known"
            )
        if latest is None:
            raise HandleLostError(
                f"tracker: no handle pose in frame {self.calibration.frame!r} has come"
            )
        age_s = now - latest[1]
        if age_s > self.limits.stale_s:
            raise HandleLostError(
                f"tracker: no handle pose for {age_s:.3f} s (limit {self.limits.stale_s} s)"
            )
        return latest[0]

    def lost(self) -> str:
        """Why the handle is lost now ("" while it is not): what :meth:`handle` raises."""
        try:
            self.handle()
        except HandleLostError as exc:
            return str(exc)
        return ""

    def summary(self) -> str:
        """The counts of accepted and refused poses, in words."""
        with self._lock:
            counts = sorted(self.counts.items())
        return ", ".join(f"{k} {v}" for k, v in counts) or "nothing"
