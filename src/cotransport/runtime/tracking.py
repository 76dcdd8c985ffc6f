"""The human's handle from a tracker: calibrated into the robot's frame, checked, kept fresh.

A motion-capture or marker tracker publishes the handle's pose in its own frame (ROS 1
``geometry_msgs/PoseStamped`` on the robot, the ``handle_pose`` message on Zenoh in the
sim). :class:`HandleTracker` takes each pose as it arrives, refuses and counts what a person
cannot have done (a pose from another frame, a non-finite one or one whose quaternion is not
a unit one, one stamped no later than the last or far ahead of the tracker's clock, one
sooner than a tracker sends them, a move faster than a person moves the handle over any
time in the last second) and what another publisher says, and gives the robot side the
latest accepted pose when a step is published, or :class:`HandleLostError` when none came
for ``stale_s`` or a second publisher spoke.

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
from collections import Counter, deque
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
#: A pose's move is judged against every pose accepted this long before it (s): the noise
#: allowance is granted once over the window, so that poses each a little beyond a
#: person's speed cannot add up to a walk faster than one (1,000 poses of +2.1 cm 1 ms apart).
WINDOW_S = 1.0
#: Poses are taken at most this often (s): 500 Hz, above any motion capture's rate here.
MIN_INTERVAL_S = 0.002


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
    window_s: float = WINDOW_S
    min_interval_s: float = MIN_INTERVAL_S

    def __post_init__(self) -> None:
        names = ("stale_s", "max_speed_mps", "max_turn_radps", "noise_m", "noise_rad")
        for name in (*names, "window_s", "min_interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(name, "a positive number", value)

    @property
    def stamp_slack_s(self) -> float:
        """How much further a source's stamps may advance than the time between their
        arrivals (s; delivery jitter): a third of ``stale_s``, so that no single pose stamped
        ahead holds the source's next poses back until the handle goes stale."""
        return self.stale_s / 3.0


class HandleTracker:
    """The latest accepted handle pose (thread-safe: poses arrive on the tracker's thread).

    One source speaks for the handle: the tracker binds to the first publisher it hears
    (``source``, a ROS caller id) and refuses the others; a second one heard within
    ``stale_s`` of the first is a conflict, and :meth:`handle` raises until it has been
    quiet for ``stale_s``: with two publishers nobody knows which is the person, and one
    that moves slower than a person could otherwise take the handle over. After the bound
    source has been quiet for ``stale_s`` (the robot has stopped), a new one may bind.

    Stamps: a pose must be stamped later than the last accepted one of its source (a
    replayed or frozen message is refused, and keeps the source bound: the handle goes
    stale), and not further ahead of it than the time between their arrivals and
    ``stamp_slack_s`` (a pose stamped in 2255 is refused, and the source's next poses are
    taken). A pose stamped more than ``stale_s`` behind the last accepted one does not keep
    the source bound either, so one stamp far ahead that was taken (the first pose heard)
    locks the source's own poses out for ``stale_s`` at most.

    Motion: a pose is taken at most every ``min_interval_s``, and only if it is within a
    person's speed and the noise allowance of every pose accepted in the last
    ``window_s`` (the allowance is granted once over the window, not per pose).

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
        self._recent: deque[tuple[FloatArray, float]] = deque()  # accepted in the window
        self._source = ""  # the publisher bound to
        self._heard_s = -math.inf  # when the bound source last spoke (accepted or not)
        self._stamp = -math.inf  # the bound source's last accepted stamp (s)
        self._stamped_s = -math.inf  # when that pose was received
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
                stamped = self._stamp_refusal(stamp_s, now)
                behind_s = -math.inf if stamp_s is None else self._stamp - stamp_s
                # It speaks, so it stays bound; not by a pose stamped far ahead, nor by its
                # own poses far behind one that was taken (then they bind it again).
                if stamped[0] != "far_stamp" and behind_s <= self.limits.stale_s:
                    self._heard_s = now
                refusal = refusal if refusal[0] else stamped
            if not refusal[0] and now - self._accepted_s() < self.limits.min_interval_s:
                refusal = ("too_fast", f"{now - self._accepted_s():.4f} s after the last pose")
            if not refusal[0]:
                refusal = self._implausible(r, now)
            if refusal[0]:
                self.counts[refusal[0]] += 1
                return f"{refusal[0].replace('_', ' ')}: {refusal[1]}"
            self._latest = (r, now)
            self._recent.append((r, now))
            if stamp_s is not None:
                self._stamp, self._stamped_s = stamp_s, now
            self.counts["accepted"] += 1
        return ""

    def _accepted_s(self) -> float:
        """(holds _lock) When the last pose was accepted (-inf before the first)."""
        return -math.inf if self._latest is None else self._latest[1]

    def _stamp_refusal(self, stamp_s: float | None, now: float) -> tuple[str, str]:
        """(holds _lock) Why the bound source's pose stamped ``stamp_s`` is refused for its
        stamp (None: the tracker does not stamp)."""
        if stamp_s is None or self._stamp == -math.inf:
            return ("", "")
        if not stamp_s > self._stamp:
            return ("old_stamp", f"stamped {stamp_s:.6f}, not after {self._stamp:.6f}")
        ahead_s = (stamp_s - self._stamp) - (now - self._stamped_s)
        if ahead_s > self.limits.stamp_slack_s:
            return ("far_stamp", f"stamped {ahead_s:.3f} s ahead of its clock")
        return ("", "")

    def _implausible(self, r: FloatArray, now: float) -> tuple[str, str]:
        """(holds _lock) Why ``r`` is not a move a person makes from each pose accepted in
        the window (and from the last one, however old)."""
        if self._latest is None:
            return ("", "")
        while self._recent and now - self._recent[0][1] > self.limits.window_s:
            self._recent.popleft()
        before = [*self._recent] if self._recent else [self._latest]
        poses = np.stack([m for m, _ in before])  # (k, 4, 4)
        dt = np.maximum(now - np.array([t for _, t in before]), 0.0)  # (k,)
        moved = np.linalg.norm(poses[:, :3, 3] - r[:3, 3], axis=1)  # (k,)
        # the angle between each rotation and r's: acos((trace(Rᵢᵀ R) - 1) / 2)
        cos = (np.einsum("kij,ij->k", poses[:, :3, :3], r[:3, :3]) - 1.0) / 2.0
        turned = np.arccos(np.clip(cos, -1.0, 1.0))
        limits = self.limits
        over_m = moved - (limits.max_speed_mps * dt + limits.noise_m)
        over_rad = turned - (limits.max_turn_radps * dt + limits.noise_rad)
        if over_m.max() > 0.0:
            i = int(np.argmax(over_m))
            return ("jump", f"moved {moved[i]:.3f} m in {dt[i]:.3f} s")
        if over_rad.max() > 0.0:
            i = int(np.argmax(over_rad))
            return ("jump", f"turned {turned[i]:.3f} rad in {dt[i]:.3f} s")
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
