"""Zenoh key expressions of the system (documented with rates and QoS in schemas/keys.md)."""

from __future__ import annotations

import re

PREFIX = "cotransport"


def state(robot: str) -> str:
    """Robot state, sim/bridge -> planner."""
    return f"{PREFIX}/{robot}/state"


def human(robot: str) -> str:
    """Observed human handle pose, sim/bridge -> predictor, planner."""
    return f"{PREFIX}/{robot}/human"


def command(robot: str) -> str:
    """Whole-body command u, planner -> sim/bridge."""
    return f"{PREFIX}/{robot}/command"


def horizon(robot: str) -> str:
    """Reference horizon r(t..t+H), predictor -> planner."""
    return f"{PREFIX}/{robot}/horizon"


def events(robot: str) -> str:
    """Run events and step records, planner -> API, recorder."""
    return f"{PREFIX}/{robot}/events"


def robot_setup(robot: str) -> str:
    """Queryable of sim or fetch_bridge: configure a run."""
    return f"{PREFIX}/{robot}/robot/setup"


def predictor_setup(robot: str) -> str:
    """Queryable of the predictor: configure a run."""
    return f"{PREFIX}/{robot}/predictor/setup"


def handle(robot: str) -> str:
    """The human's handle in the tracker's frame, a tracker -> sim."""
    return f"{PREFIX}/{robot}/handle"


def estop(robot: str) -> str:
    """E-stop (latching) of a robot."""
    return f"{PREFIX}/{robot}/estop"


#: Liveliness tokens of the pose workers: cotransport/workers/<id>.
WORKERS = f"{PREFIX}/workers/*"
#: A pose worker's id (a token of another is not a worker's).
WORKER_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


def worker_token(worker_id: str) -> str:
    return f"{PREFIX}/workers/{worker_id}"


def worker_evaluate(worker_id: str) -> str:
    """A worker's own queryable: Zenoh does not balance queries, the planner picks."""
    return f"{PREFIX}/evaluate/{worker_id}"


def worker_id_of(token_key: str) -> str:
    """The worker id of a liveliness token key."""
    return token_key.rsplit("/", 1)[-1]


#: Liveliness tokens of the simulators: cotransport/sims/<id>.
SIMS = f"{PREFIX}/sims/*"
#: A simulator's id: no '-', so that the robot namespaces '<id>-…' it runs experiments on
#: are never another simulator's.
SIM_ID = re.compile(r"[A-Za-z0-9_]{1,32}")
#: The id of the simulator that also serves every namespace no other simulator owns.
DEFAULT_SIM = "sim"


def sim_token(sim_id: str) -> str:
    return f"{PREFIX}/sims/{sim_id}"


def sim_robots(sim_id: str) -> str:
    """The robot namespaces a simulator owns, as a key chunk: '<id>-…'."""
    return f"{sim_id}-$*"


def sim_robot(sim_id: str, slot: int) -> str:
    """The robot namespace of an experiment's batch slot ``slot`` on simulator ``sim_id``."""
    return f"{sim_id}-x{slot}"


def sim_of(robot: str) -> str:
    """The id of the simulator that owns ``robot`` ('' for a namespace none owns)."""
    head, dash, _ = robot.partition("-")
    return head if dash and SIM_ID.fullmatch(head) else ""


def robot_key(key: str) -> tuple[str, str] | None:
    """The robot and the segment of a robot key ``cotransport/<robot>/<segment>`` (one
    chunk), or None for another key."""
    parts = key.split("/")
    return (parts[1], parts[2]) if len(parts) == 3 and parts[0] == PREFIX else None


def robot_of(key: str) -> str:
    """The robot namespace of a key cotransport/<robot>/…"""
    return key.split("/", 2)[1]
