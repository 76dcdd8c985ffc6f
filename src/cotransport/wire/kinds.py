"""The message kinds and the keys they travel on, in one table.

Each kind has a schema (``schemas/<kind>.json``) and, if it carries arrays, a frame layout
(:class:`Layout`, its shapes written through the robot's dimensions). Each key
(:data:`CHANNELS`) names the kind put or asked on it, its QoS class, who publishes and who
listens. ``schemas/keys.md``'s two tables are this module written out (:func:`key_table`,
:func:`array_table`; a test holds them equal), and what else names a kind derives from
here: :data:`~cotransport.wire.messages.KINDS`, :data:`~cotransport.wire.frames.LAYOUTS`,
:func:`kind_of_key` (the recorder's and the live view's), the planner's mailbox
(:data:`PLANNER_WAITS_FOR`) and the publishers' QoS (:func:`qos_of_key`).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cotransport.numerics.kinematics import N_INPUT, N_THETA
from cotransport.wire import keys

Shape = tuple[int, ...]
#: A dimension: a constant, a field of the header (or of a block), or ``"horizon + 1"``.
Dim = int | str


@dataclass(frozen=True)
class Array:
    """One array of a frame: its name and its shape."""

    name: str
    shape: tuple[Dim, ...]

    def resolve(self, fields: dict[str, Any]) -> Shape:
        return tuple(_dim(d, fields) for d in self.shape)

    def prose(self, name: str) -> str:
        return f"`{name}` ({', '.join(map(str, self.shape))})"


def _dim(dim: Dim, fields: dict[str, Any]) -> int:
    if isinstance(dim, int):
        return dim
    if dim == "horizon + 1":
        return int(fields["horizon"]) + 1
    return int(fields[dim])


@dataclass(frozen=True)
class Layout:
    """The arrays of a framed kind, in the order their bytes follow the header: first
    ``arrays`` (dimensions from the header), then ``per_problem`` for each of the header's
    ``problems`` i (named ``p<i>.<name>``), then ``per_block`` for each of its ``blocks`` j
    (named ``b<j>.<name>``, dimensions from the block)."""

    arrays: tuple[Array, ...] = ()
    per_problem: tuple[Array, ...] = ()
    per_block: tuple[Array, ...] = ()

    def __call__(self, header: dict[str, Any]) -> list[tuple[str, Shape]]:
        out = [(a.name, a.resolve(header)) for a in self.arrays]
        for i in range(len(self.per_problem and header["problems"])):
            out += [(f"p{i}.{a.name}", a.resolve(header)) for a in self.per_problem]
        for j, block in enumerate(self.per_block and header["blocks"]):
            out += [(f"b{j}.{a.name}", a.resolve(block)) for a in self.per_block]
        return out

    def prose(self) -> str:
        """keys.md's words for it."""
        parts = [", ".join(a.prose(a.name) for a in self.arrays)] if self.arrays else []
        if self.per_problem:
            names = ", ".join(a.prose(f"p<i>.{a.name}") for a in self.per_problem)
            parts.append(f"for each problem i: {names}")
        if self.per_block:
            names = ", ".join(a.prose(f"b<j>.{a.name}") for a in self.per_block)
            parts.append(f"{'then ' if parts else ''}for each block j: {names}")
        return "; ".join(parts)


def _per_lane(*arrays: tuple[str, Dim]) -> Layout:
    return Layout(tuple(Array(name, ("lanes", width)) for name, width in arrays))


#: Every kind and, for those that carry arrays (frames), their layout.
KIND_LAYOUTS: dict[str, Layout | None] = {
    "robot_state": _per_lane(
        ("base_xy", 2), ("theta", N_THETA), ("ee_pose", 6), ("u_executed", N_INPUT)
    ),
    "human_observation": _per_lane(("pose", 6)),
    "reference_horizon": Layout((Array("poses", ("lanes", "horizon + 1", 6)),)),
    "command": _per_lane(("u", N_INPUT)),
    "candidate_request": Layout(
        per_problem=(
            Array("Q", (6, 6)),
            Array("R", (N_INPUT, N_INPUT)),
            Array("Sigma", (3, 3)),
        ),
        per_block=(
            Array("candidates", ("trials", "candidates", N_THETA)),
            Array("base_xy", ("trials", 2)),
            Array("theta0", ("trials", N_THETA)),
            Array("r_horizon", ("trials", "horizon + 1", 6)),
        ),
    ),
    "candidate_reply": Layout(per_block=(Array("costs", ("trials", "candidates")),)),
    "run_setup": None,
    "setup_reply": None,
    "run_event": None,
    "estop": None,
    "handle_pose": None,
    "error_reply": None,
}


class Qos(enum.Enum):
    """keys.md's QoS classes (each one's options: ``zenoh_config.PUBLISHER_OPTIONS``)."""

    CONTROL = "control"  # never dropped, top priority, not batched
    EVENTS = "events"  # dropped under congestion, low priority
    QUERY = "query"
    LIVELINESS = "liveliness"


@dataclass(frozen=True)
class Channel:
    """A key and what travels on it.

    Attributes:
        key: The key of a robot's (or a worker's) name.
        kind: What is put on it, or asked (a query); None for a liveliness token.
        reply: A query's answer.
        publishers: Who puts (or asks, or holds the token); alternatives.
        subscribers: Who listens (or answers).
        rate: How often, in words.
        note: What keys.md says beside the schema's name.
        name: Whose name the key takes.
    """

    key: Callable[[str], str]
    qos: Qos
    kind: str | None
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    rate: str
    reply: str | None = None
    note: str = ""
    name: str = "<robot>"

    @property
    def pattern(self) -> str:
        """The key as keys.md writes it."""
        return self.key(self.name)

    @property
    def segment(self) -> str:
        """What follows ``cotransport/<robot>/`` (robot keys)."""
        return self.key("r").split("/", 2)[2]

    def row(self) -> str:
        """keys.md's row of the key table."""
        if self.kind is None:
            schema = "(liveliness token)"
        elif self.reply is not None:
            schema = f"{self.kind} → {self.reply}"
        else:
            schema = self.kind + (" (frame)" if KIND_LAYOUTS[self.kind] else "")
        schema += f" {self.note}" if self.note else ""
        who = " / ".join(self.publishers)
        if self.qos is Qos.QUERY:
            parties = f"{who} `get` → {' / '.join(self.subscribers)} queryable"
        else:
            parties = f"{who} → {', '.join(self.subscribers)}"
        return f"| `{self.pattern}` | {schema} | {parties} | {self.rate} | {self.qos.value} |"


ROBOT_SIDES = ("sim", "fetch_bridge")
CHANNELS: tuple[Channel, ...] = (
    Channel(
        keys.state, Qos.CONTROL, "robot_state", ROBOT_SIDES, ("planner",),
        "every control step (10 Hz, or as fast as commands arrive in lockstep)",
    ),
    Channel(
        keys.human, Qos.CONTROL, "human_observation", ROBOT_SIDES, ("predictor", "planner"),
        "every control step",
    ),
    Channel(
        keys.horizon, Qos.CONTROL, "reference_horizon", ("predictor",), ("planner",),
        "one per human observation",
    ),
    Channel(
        keys.command, Qos.CONTROL, "command", ("planner",),
        (" / ".join(ROBOT_SIDES), "predictor (its run's liveness)"), "one per control step",
    ),
    Channel(
        keys.events, Qos.EVENTS, "run_event", ("planner",),
        ("API", "recorder", "live view", "observers"), "run start/end, one per step",
    ),
    Channel(
        keys.estop, Qos.CONTROL, "estop", ("operator (`cotransport estop`)",), ("fetch_bridge",),
        "on demand", note="(signed by its `authority`, if named)",
    ),
    Channel(
        keys.handle, Qos.CONTROL, "handle_pose", ("a tracker", "`scripts/drive_handle.py`"),
        ("sim",), "as the tracker measures (100 Hz for motion capture)",
    ),
    Channel(
        keys.robot_setup, Qos.QUERY, "run_setup", ("planner",), ROBOT_SIDES, "once per run",
        reply="setup_reply", note="(ok false: an error_reply)",
    ),
    Channel(
        keys.predictor_setup, Qos.QUERY, "run_setup", ("planner",), ("predictor",),
        "once per run", reply="setup_reply", note="(ok false: an error_reply)",
    ),
    Channel(
        keys.worker_evaluate, Qos.QUERY, "candidate_request", ("planner",),
        ("one pose worker's",), "one per worker per control step", reply="candidate_reply",
        note="(frames), or error_reply as `reply_err`", name="<worker>",
    ),
    Channel(
        keys.worker_token, Qos.LIVELINESS, None, ("pose worker",), ("planner",),
        "while the worker lives", name="<worker>",
    ),
)  # fmt: skip

#: The frames a robot's run gives its planner each step, by key segment: what the planner's
#: mailbox holds (the robot side's state and observation, the predictor's horizon).
PLANNER_WAITS_FOR: dict[str, str] = {
    c.segment: c.kind
    for c in CHANNELS
    if c.kind and KIND_LAYOUTS[c.kind] and c.qos is Qos.CONTROL and "planner" in c.subscribers
}
#: The key of each of those segments, from the robot's name.
KEY_OF_SEGMENT: dict[str, Callable[[str], str]] = {
    c.segment: c.key for c in CHANNELS if c.qos in (Qos.CONTROL, Qos.EVENTS)
}
#: The kind put on each robot key, by its last segment (queries and tokens carry none).
KIND_OF_SEGMENT: dict[str, str] = {
    c.segment: c.kind for c in CHANNELS if c.kind and c.qos in (Qos.CONTROL, Qos.EVENTS)
}


def kind_of_key(key: str) -> str | None:
    """The kind put on a robot key (``cotransport/<robot>/<segment>``), or None."""
    parsed = keys.robot_key(key)
    return KIND_OF_SEGMENT.get(parsed[1]) if parsed else None


def qos_of_key(key: str) -> Qos | None:
    """The QoS class of a robot key that is put on, or None."""
    kind = kind_of_key(key)
    return next(c.qos for c in CHANNELS if c.kind == kind and c.reply is None) if kind else None


def key_table() -> str:
    """keys.md's table of keys."""
    head = "| key | schema | publisher → subscribers | rate | QoS |\n|---|---|---|---|---|"
    return "\n".join([head, *(c.row() for c in CHANNELS)])


def array_table() -> str:
    """keys.md's table of the frames' arrays."""
    rows = [f"| {kind} | {layout.prose()} |" for kind, layout in KIND_LAYOUTS.items() if layout]
    return "\n".join(["| kind | arrays |", "|---|---|", *rows])
