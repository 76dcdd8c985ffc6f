"""The live view as processes: a Foxglove WebSocket client sees a run of a real stack, in the
SDK's subprotocol and, through the view's relay, in the older one (Foxglove's own reference
client of it, under node); bad clients of either and bad messages cannot slow the control
loop, and the view never speaks on the bus."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from cotransport.apps.stack import Stack, free_port, local_stack
from cotransport.numerics.kinematics import MODEL_PATH
from cotransport.numerics.urdf import rotation_rpy
from cotransport.runtime import zenoh_config
from cotransport.services.viz.service import SHOWN_KEYS

from .foxglove_client import SUBPROTOCOL, V1_SUBPROTOCOL, FoxgloveClient, ReferenceV1Client
from .helpers import Planner, TrialOutcome, chain_to_world, in_process_cost

ROBOT = "fetch0"  # the view's default robot
#: A greedy design ranking by J* alone (the default, `guarded`, adds a charge near the joint
#: limits), so the chosen pose is the cheapest candidate shown.
SPEC: dict[str, Any] = {
    "trajectory": "A", "variant": "PO-HU", "q": 0.4, "n_points": 40, "design": "nullspace",
}  # fmt: skip
LAYOUT = Path(__file__).parents[2] / "services" / "viz" / "foxglove-layout.json"


@pytest.fixture(scope="module")
def viz_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    port, v1_port = free_port(), free_port()
    with local_stack(
        tmp_path_factory.mktemp("viz") / "logs", workers=2, viz_port=port, viz_v1_port=v1_port
    ) as stack:
        stack.viz_port = port  # type: ignore[attr-defined]
        stack.viz_v1_port = v1_port  # type: ignore[attr-defined]
        yield stack


@pytest.fixture(scope="module")
def planner(viz_stack: Stack) -> Iterator[Planner]:
    p = Planner(viz_stack.endpoint)
    assert p.pool.wait_for(2, 30.0), "pose workers did not come up"
    yield p
    p.close()


PREFIX = f"cotransport/{ROBOT}"
#: Channels a client is told of, by topic, with their schemas' names (not all of them).
CHANNELS = {
    f"{PREFIX}/state/links": "foxglove.FrameTransforms",
    f"{PREFIX}/state/ee_pose": "foxglove.PoseInFrame",
    f"{PREFIX}/human/pose": "foxglove.PoseInFrame",
    f"{PREFIX}/horizon/poses": "foxglove.PosesInFrame",
    f"{PREFIX}/events/step": "cotransport.StepSeries",
    f"{PREFIX}/events/candidates": "foxglove.PosesInFrame",
    f"{PREFIX}/events/chosen": "foxglove.PoseInFrame",
    f"{PREFIX}/events/log": "foxglove.Log",
    f"{PREFIX}/events": "run_event",
    f"{PREFIX}/state": "robot_state",
    "/robot_description": "std_msgs/String",
}


def port_of(stack: Stack, subprotocol: str = SUBPROTOCOL) -> int:
    if subprotocol == V1_SUBPROTOCOL:
        return int(stack.viz_v1_port)  # type: ignore[attr-defined]
    return int(stack.viz_port)  # type: ignore[attr-defined]


def run_in_thread(planner: Planner) -> tuple[threading.Thread, dict[str, TrialOutcome]]:
    outcome: dict[str, TrialOutcome] = {}
    thread = threading.Thread(target=lambda: outcome.update(result=planner.run(**SPEC)))
    thread.start()
    return thread, outcome


def test_a_foxglove_client_sees_the_run(viz_stack: Stack, planner: Planner) -> None:
    client = FoxgloveClient(port_of(viz_stack))
    assert client.ws.subprotocol == SUBPROTOCOL
    client.pump(1.0)  # the server's info and its channels
    client.send("getParameters", parameterNames=["/robot_description"], id="urdf")
    thread, outcome = run_in_thread(planner)
    log = f"cotransport/{ROBOT}/events/log"
    assert client.pump_until(  # the run over; the model, sent once a second, read too
        lambda: (
            not thread.is_alive()
            and len(client.messages[log]) >= 2
            and bool(client.messages["/robot_description"])
        ),
        120,
    )
    client.pump(0.5)
    client.close()
    check_the_run(client, outcome)


def test_the_reference_v1_client_sees_the_run(viz_stack: Stack, planner: Planner) -> None:
    """``@foxglove/ws-protocol``, offering only ``foxglove.websocket.v1`` as Lichtblick and
    Foxglove Studio do, on the view's port of it: every channel, every message, as above."""
    client = ReferenceV1Client(port_of(viz_stack, V1_SUBPROTOCOL))
    T, messages = SPEC["n_points"], client.messages
    try:
        assert client.pump_until(
            lambda: set(CHANNELS) <= set(client.topics()) and client.parameters, 30
        ), client.errors
        thread, outcome = run_in_thread(planner)
        client.pump_until(  # the run over, and its last messages read
            lambda: (
                not thread.is_alive()
                and len(messages[f"{PREFIX}/events/log"]) >= 2
                and len(messages[f"{PREFIX}/state"]) >= T
                and len(messages[f"{PREFIX}/state/links"]) >= T
                and len(messages[f"{PREFIX}/events/step"]) >= T - 1
                and len(messages[f"{PREFIX}/events/candidates"]) >= T - 1
                and bool(messages["/robot_description"])  # sent once a second
            ),
            120,
        )
        thread.join(120)
    finally:
        client.close()
    assert client.subprotocol == V1_SUBPROTOCOL
    assert client.errors == []
    check_the_run(client, outcome)


def test_each_port_speaks_its_subprotocol_only(viz_stack: Stack) -> None:
    """The SDK's port answers 400 to the older name (why the relay exists), the relay's to the
    SDK's: a client always knows which protocol it speaks."""
    for port, offered in (
        (port_of(viz_stack), V1_SUBPROTOCOL),
        (port_of(viz_stack, V1_SUBPROTOCOL), SUBPROTOCOL),
    ):
        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://127.0.0.1:{port}", subprotocols=[offered], open_timeout=10)
        assert refused.value.response.status_code == 400, (port, offered)


def check_the_run(
    client: FoxgloveClient | ReferenceV1Client, outcome: dict[str, TrialOutcome]
) -> None:
    """What ``client`` read of a run of :data:`SPEC`: every channel, valid, every step."""
    T = SPEC["n_points"]
    result = outcome["result"]
    assert result.steps == T - 1
    assert result.deadline_misses == 0

    assert "parameters" in client.server_info["capabilities"]
    assert client.parameters["/robot_description"] == MODEL_PATH.read_text()
    topics = client.topics()
    prefix, log = f"cotransport/{ROBOT}", f"cotransport/{ROBOT}/events/log"
    assert {t: topics[t]["schemaName"] for t in CHANNELS} == CHANNELS
    for topic, channel in topics.items():  # every message valid against its channel's schema
        assert (channel["encoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
        validator = jsonschema.Draft7Validator(json.loads(channel["schema"]))
        for message in client.messages[topic]:
            validator.validate(message)
    assert client.messages["/robot_description"][-1] == {"data": MODEL_PATH.read_text()}

    # every step of the run, drawn: the robot where the robot side measured its EE
    states = client.messages[f"{prefix}/state"]
    links = client.messages[f"{prefix}/state/links"]
    assert len(states) == len(links) == T
    for state, message in zip(states, links, strict=True):
        gripper = chain_to_world("gripper_link", message["transforms"])
        x, y, z, roll, pitch, yaw = state["ee_pose"][0]
        assert np.allclose(gripper[:3, 3], [x, y, z], atol=1e-9)
        assert np.allclose(gripper[:3, :3], rotation_rpy(roll, pitch, yaw), atol=1e-9)
    steps = client.messages[f"{prefix}/events/step"]
    assert [s["step"] for s in steps] == list(range(T - 1))
    assert len(client.messages[f"{prefix}/events/candidates"]) == T - 1
    for series in steps:  # the chosen pose is the cheapest candidate (all of them shown)
        assert 0 < series["plan_ms"] <= series["tick_ms"]
        assert len(series["costs"]) == series["candidates"] <= 16
        assert series["cost"] == min(series["costs"])
    lines = [m["message"] for m in client.messages[log]]
    assert lines[0].endswith("started")
    assert lines[-1].endswith(f"finished after {T - 1} steps")

    # the layout shipped for Foxglove names only topics the view serves
    layout = json.loads(LAYOUT.read_text())
    named = set()
    for config in layout["configById"].values():
        named |= set(config.get("topics", {}))
        named |= {p["value"].split(".")[0] for p in config.get("paths", [])}
        named |= {config["topicToRender"]} if "topicToRender" in config else set()
    assert named
    assert named <= set(topics), named - set(topics)


@contextlib.contextmanager
def bad_clients(port: int, subprotocol: str = SUBPROTOCOL) -> Iterator[Counter[str]]:
    """The bad clients of :mod:`stack.bad_clients`, in their own process, while the body
    runs; then what they did."""
    process = subprocess.Popen(
        [sys.executable, "-m", "stack.bad_clients", str(port), subprotocol],
        cwd=Path(__file__).parents[1],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert process.stdout is not None
    assert process.stdout.readline().strip() == "ready"
    done: Counter[str] = Counter()
    try:
        yield done
    finally:
        process.terminate()
        out, _ = process.communicate(timeout=30)
    done.update(json.loads(out.splitlines()[-1]))


@pytest.mark.parametrize("subprotocol", [SUBPROTOCOL, V1_SUBPROTOCOL])
def test_bad_clients_cannot_slow_the_control_loop(
    viz_stack: Stack, planner: Planner, subprotocol: str
) -> None:
    port = port_of(viz_stack, subprotocol)
    with bad_clients(port, subprotocol) as done:  # all three at work, then the run
        result = planner.run(**SPEC)
    assert done["slow_subscribed"] > 10  # they were there, all through the run
    assert done["garbage_frames"] >= 200
    assert done["storm_subscriptions"] >= 200
    expected = in_process_cost(SPEC)
    assert result.deadline_misses == 0
    assert abs(result.cost_total - expected) <= 1e-9 * expected  # the same run, to the bit
    assert viz_stack.processes["viz"].poll() is None
    # and it still serves: a new client sees the next run
    client = FoxgloveClient(port, subprotocol=Subprotocol(subprotocol))
    thread, _ = run_in_thread(planner)
    links = f"cotransport/{ROBOT}/state/links"
    assert client.pump_until(lambda: len(client.messages[links]) >= 10, 60)
    thread.join(120)
    client.close()


def test_the_view_is_passive_and_rejects_bad_messages(viz_stack: Stack) -> None:
    """A view of a robot of its own: what it declares on the bus (nothing but subscribers),
    and what it does with messages that break the contract (rejects and counts them)."""
    robot, port = "quiet0", free_port()
    viz_stack.start(
        "viz-quiet", "cotransport.services.viz", "--robot", robot, "--port", str(port),
        "--v1-port", str(free_port()),
    )  # fmt: skip
    viz_stack.wait_ready()
    session = zenoh.open(zenoh_config.config("client", [viz_stack.endpoint]))
    heard: list[str] = []  # samples on the robot's keys
    queried: list[str] = []  # queries of its setup keys or of a worker's
    tokens: list[str] = []  # liveliness tokens declared

    def answer(query: zenoh.Query) -> None:
        with query:
            queried.append(str(query.key_expr))

    subscriber = session.declare_subscriber(
        f"cotransport/{robot}/**", lambda sample: heard.append(str(sample.key_expr))
    )
    queryables = [
        session.declare_queryable(key, answer)
        for key in (f"cotransport/{robot}/**", "cotransport/evaluate/**")
    ]
    liveliness = session.liveliness().declare_subscriber(
        "cotransport/**", lambda sample: tokens.append(str(sample.key_expr))
    )
    time.sleep(0.5)
    client = FoxgloveClient(port)
    bad = [
        b"\xff\xfe not json",
        json.dumps({"robot": robot, "kind": "step"}).encode(),  # fields missing
        json.dumps(  # another robot's, on this robot's key
            {"robot": "other", "run_id": "r", "kind": "started", "stamp_us": 1, "lanes": 1}
        ).encode(),
        b"CTF1" + os.urandom(64),
    ]
    sent = 0
    with bad_clients(port):
        for i in range(40):
            name = SHOWN_KEYS[i % len(SHOWN_KEYS)]
            session.put(f"cotransport/{robot}/{name}", bad[i % len(bad)])
            sent += 1
            time.sleep(0.01)
        uneven = {  # valid by its schema, but two candidates and one cost (keys.md, rule 12)
            "robot": robot, "run_id": "r", "kind": "step", "stamp_us": 1, "step": 0,
            "lanes": 1, "tick_us": 1.0, "sources": {"local": 2},
            "candidates": [[0.0] * 8] * 2, "costs": [1.0],
        }  # fmt: skip
        session.put(f"cotransport/{robot}/events", json.dumps(uneven).encode())
        sent += 1
        status = f"cotransport/{robot}/viz"
        assert client.pump_until(
            lambda: client.messages[status] and client.messages[status][-1]["rejected"] >= sent,
            30,
        )
    counts = client.messages[status][-1]
    assert counts["rejected"] == sent
    assert counts["shown"] == 0
    assert counts["dropped"] == 0
    assert viz_stack.processes["viz-quiet"].poll() is None
    assert all(key.rsplit("/", 1)[-1] in SHOWN_KEYS for key in heard), heard  # ours only
    assert len(heard) == sent
    assert queried == []
    assert tokens == []
    client.close()
    for queryable in queryables:
        queryable.undeclare()
    liveliness.undeclare()
    subscriber.undeclare()
    session.close()
