"""MCAP recordings read back with the mcap reader: what was published, typed, in Foxglove's
schemas too; complete after a normal stop, recoverable after kill -9."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.exceptions import McapError

from cotransport.apps.stack import Stack
from cotransport.numerics.kinematics import MODEL_PATH
from cotransport.runtime import zenoh_config
from cotransport.runtime.recording import (
    MAX_CHANNELS,
    McapRecorder,
    RecordedMessage,
    SessionRecorder,
    read_messages,
    recover_messages,
    repair,
)
from cotransport.runtime.scene import (
    FOXGLOVE_SCHEMAS,
    ROBOT_DESCRIPTION_TOPIC,
    quaternion_from_rpy,
)
from cotransport.wire.frames import PER_LANE, json_form_schema
from cotransport.wire.kinds import KIND_OF_SEGMENT
from cotransport.wire.messages import Contract, load_schemas
from stack.helpers import Planner, chain_to_world, wait_until

from .helpers import SHORT, TERMINAL, ApiServer

ROBOT = "rec0"
#: Foxglove's views of a key, one per message of the key.
FOXGLOVE_CHANNELS = {
    "state/ee_pose": "foxglove.PoseInFrame",
    "state/tf": "foxglove.FrameTransforms",
    "state/links": "foxglove.FrameTransforms",
    "human/pose": "foxglove.PoseInFrame",
    "horizon/poses": "foxglove.PosesInFrame",
}
#: Foxglove's views of the run events: one per step event, or (the log) per start and end.
EVENT_CHANNELS = {
    "events/step": "cotransport.StepSeries",
    "events/chosen": "foxglove.PoseInFrame",
    "events/candidates": "foxglove.PosesInFrame",
    "events/log": "foxglove.Log",
}


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), written out."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rotation_quaternion(q: dict[str, float]) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_quaternion_of_zyx_euler_angles() -> None:
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform(-np.pi, np.pi, (200, 3)) * [1, 0.49, 1]:
        q = quaternion_from_rpy(roll, pitch, yaw)
        assert np.linalg.norm(list(q.values())) == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(rotation_quaternion(q), rotation_rpy(roll, pitch, yaw), atol=1e-12)


CONTRACT = Contract()


def state_message(robot: str, step: int) -> bytes:
    head = {"robot": robot, "run_id": "unit", "step": step, "stamp_us": 17 * 10**14 + step}
    arrays = [
        ("base_xy", np.array([[0.01 * step, 0.0]])),
        ("theta", np.full((1, 8), 0.1)),
        ("ee_pose", np.array([[1.0, 0.0, 0.9, 0.0, 0.2, 0.01 * step]])),
        ("u_executed", np.zeros((1, 9))),
    ]
    return CONTRACT.encode_frame("robot_state", {**head, "lanes": 1}, arrays)


def recorded_form(key: str, payload: bytes) -> bytes:
    """What a recording holds for a published payload: a frame as its JSON form."""
    kind = KIND_OF_SEGMENT[key.rsplit("/", 1)[1]]
    if kind not in PER_LANE:
        return payload
    form = CONTRACT.decode_frame(kind, payload).json_form()
    return json.dumps(form, separators=(",", ":")).encode()


def published(listener: Listener, key: str) -> list[bytes]:
    return [recorded_form(key, p) for p in listener.payloads(key)]


def schema_documents() -> dict[str, Any]:
    """A recording's channel schemas by name: frames' JSON forms, messages', Foxglove's."""
    schemas = load_schemas()
    forms = {kind: json_form_schema(kind, schemas[kind]) for kind in PER_LANE}
    return {**schemas, **forms, **FOXGLOVE_SCHEMAS}


def test_a_file_cut_anywhere_gives_back_a_prefix(tmp_path: Path) -> None:
    """Truncated at any byte, a recording yields the messages of its complete chunks, in
    order, and never fails to read."""
    path = tmp_path / "full.mcap"
    with McapRecorder(path, chunk_size=2048, flush_interval_s=0.0) as recorder:
        for step in range(120):
            assert recorder.write(f"cotransport/{ROBOT}/state", state_message(ROBOT, step))
        assert not recorder.write(f"cotransport/{ROBOT}/state", b'{"robot": 1}')  # invalid
        assert recorder.rejected[f"cotransport/{ROBOT}/state"] == 1
    full = recover_messages(path)
    assert full.complete
    # state, its ee_pose, tf and links views, and the model file once
    assert len(full.messages) == 4 * 120 + 1
    assert sorted(full.messages) == sorted(read_messages(path))
    data = path.read_bytes()
    counts = []
    for cut in range(0, len(data), len(data) // 200 + 1):
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        recovered = recover_messages(part)
        assert not recovered.complete
        assert recovered.messages == full.messages[: len(recovered.messages)]
        counts.append(len(recovered.messages))
    assert counts == sorted(counts)
    assert counts[-1] > 0.9 * len(full.messages)  # all but the unfinished tail


def test_other_keys_are_recorded_as_they_come(tmp_path: Path) -> None:
    path = tmp_path / "keys.mcap"
    estop = {"robot": ROBOT, "engaged": True, "stamp_us": 5, "reason": "test"}
    with McapRecorder(path) as recorder:
        assert recorder.write(f"cotransport/{ROBOT}/estop", json.dumps(estop).encode())
        assert recorder.write("cotransport/other/thing", b'{"any": [1, 2]}')  # no schema
        assert not recorder.write("cotransport/other/thing", b"[1, 2]")  # not an object
        assert not recorder.write(f"cotransport/{ROBOT}/command", b"{}")  # breaks its schema
    messages = {m.topic: m for m in read_messages(path)}
    assert set(messages) == {f"cotransport/{ROBOT}/estop", "cotransport/other/thing"}
    assert messages[f"cotransport/{ROBOT}/estop"].schema == "estop"
    assert messages[f"cotransport/{ROBOT}/estop"].publish_time_ns == 5000  # µs to ns
    assert messages["cotransport/other/thing"].schema == ""


NODE_READER = Path(__file__).parents[1] / "node" / "read_mcap.mjs"
NODE_VALIDATOR = Path(__file__).parents[1] / "node" / "validate.mjs"


def foxglove_read(path: Path) -> dict[str, Any]:
    """What Foxglove's own reader (@mcap/core under node, ``tests/node``) reads of a file:
    its channels, messages per topic; every message parsed as JSON."""
    done = subprocess.run(
        ["node", str(NODE_READER), str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def same_as_ours(path: Path, messages: list[RecordedMessage]) -> None:
    """Foxglove's reader and ours read the same channels and messages, and ajv (under node)
    finds every message valid against the JSON Schema its channel carries."""
    checked = subprocess.run(
        ["node", str(NODE_VALIDATOR), "mcap", str(path)], capture_output=True, text=True, timeout=60
    )
    assert checked.returncode == 0, (checked.stdout[-2000:], checked.stderr[-2000:])
    verdict = json.loads(checked.stdout)
    assert verdict["messages"] == len(messages)
    assert verdict["schemas"] == len({m.schema for m in messages if m.schema})
    theirs = foxglove_read(path)
    assert theirs["messages"] == dict(Counter(m.topic for m in messages))
    assert theirs["parsed"] == len(messages)
    ours = {m.topic: (m.message_encoding, m.schema, m.schema_encoding) for m in messages}
    for channel in theirs["channels"]:
        encoding = (channel["messageEncoding"], channel["schemaName"], channel["schemaEncoding"])
        assert ours[channel["topic"]] == encoding


def test_what_no_viewer_could_read_is_left_out(tmp_path: Path) -> None:
    """Hostile samples: raw JSON on a Foxglove channel's topic, integers and stamps no MCAP
    field holds, deep nesting, other encodings, and a flood of made-up keys."""
    path = tmp_path / "hostile.mcap"
    big = str(10**400)
    hostile = {
        f"cotransport/{ROBOT}/state/ee_pose": b'{"pose": 1}',  # the recorder's own topic
        f"cotransport/{ROBOT}/events": b'{"stamp_us": ' + str(2**64).encode() + b"}",
        "cotransport/other/a": b'{"x": ' + big.encode() + b"}",
        "cotransport/other/b": b"[" * 100_000 + b"]" * 100_000,
        "cotransport/other/c": '{"x": 1}'.encode("utf-16"),
        "cotransport/other/d": b'\xef\xbb\xbf{"x": 1}',
    }
    with McapRecorder(path) as recorder:
        for key, payload in hostile.items():
            assert not recorder.write(key, payload), key
        kept = sum(
            recorder.write(f"cotransport/flood/k{i}", b"{}") for i in range(MAX_CHANNELS + 50)
        )
        assert kept <= MAX_CHANNELS
        assert sum(recorder.rejected.values()) == len(hostile) + MAX_CHANNELS + 50 - kept
    messages = read_messages(path)  # complete and readable, by ours and by Foxglove's
    assert len({m.topic for m in messages}) == kept
    assert all(m.topic.startswith("cotransport/flood/") for m in messages)
    same_as_ours(path, messages)


class Listener:
    """The test's own subscriber: every sample of a key expression ``…/**``, with its arrival
    time. Ready once a probe put from another session came back through the router (then
    the subscription is there before anything of a run is published)."""

    def __init__(self, endpoint: str, key_expr: str) -> None:
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self.samples: dict[str, list[tuple[bytes, float]]] = defaultdict(list)
        self._lock = threading.Lock()
        self._probe = key_expr.removesuffix("**") + "listener-probe"
        self._probed = threading.Event()
        self._subscriber = self.session.declare_subscriber(key_expr, self._on_sample)
        with zenoh.open(zenoh_config.config("client", [endpoint])) as other:
            for _ in range(300):  # 30 s at most
                other.put(self._probe, b"")
                if self._probed.wait(0.1):
                    break
        assert self._probed.is_set(), f"{key_expr}: the subscription never reached the router"

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if str(sample.key_expr) == self._probe:
            self._probed.set()
            return
        with self._lock:
            self.samples[str(sample.key_expr)].append((sample.payload.to_bytes(), time.monotonic()))

    def payloads(self, key: str) -> list[bytes]:
        with self._lock:
            return [p for p, _ in self.samples[key]]

    def close(self) -> None:
        self._subscriber.undeclare()
        self.session.close()


@pytest.fixture
def listener(stack: Stack) -> Iterator[Listener]:
    heard = Listener(stack.endpoint, f"cotransport/{ROBOT}/**")
    yield heard
    heard.close()


@pytest.fixture(scope="module")
def api(stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ApiServer]:
    data = tmp_path_factory.mktemp("recording-api")
    server = ApiServer(stack.endpoint, data, data / "api.log", env={"COTRANSPORT_SIM_ROBOT": ROBOT})
    server.wait_ready(workers=2)
    yield server
    server.stop()


def by_topic(messages: list[RecordedMessage]) -> dict[str, list[RecordedMessage]]:
    out: dict[str, list[RecordedMessage]] = {}
    for message in messages:
        out.setdefault(message.topic, []).append(message)
    return out


def check_typed(messages: list[RecordedMessage], robot: str) -> None:
    """Every channel has its schema, inlined, and every message validates against it."""
    documents = schema_documents()
    topics = by_topic(messages)
    (description,) = topics.pop(ROBOT_DESCRIPTION_TOPIC)  # once, for the 3D panel's URDF layer
    assert description.schema == "std_msgs/String"
    assert description.json() == {"data": MODEL_PATH.read_text()}
    for topic, recorded in topics.items():
        suffix = topic.removeprefix(f"cotransport/{robot}/")
        expected = KIND_OF_SEGMENT.get(suffix) or {**FOXGLOVE_CHANNELS, **EVENT_CHANNELS}[suffix]
        assert {m.schema for m in recorded} == {expected}, topic
        assert {(m.schema_encoding, m.message_encoding) for m in recorded} == {
            ("jsonschema", "json")
        }
        validator = jsonschema.Draft7Validator(documents[expected])
        for message in recorded:
            validator.validate(message.json())
    # the Foxglove poses are the project's poses
    states = [m.json() for m in topics[f"cotransport/{robot}/state"]]
    poses = [m.json() for m in topics[f"cotransport/{robot}/state/ee_pose"]]
    assert len(states) == len(poses)
    for state, pose in zip(states, poses, strict=True):
        x, y, z, roll, pitch, yaw = state["ee_pose"][0]  # the first lane is drawn
        position = pose["pose"]["position"]
        assert [position["x"], position["y"], position["z"]] == [x, y, z]
        rotation = rotation_quaternion(pose["pose"]["orientation"])
        assert np.allclose(rotation, rotation_rpy(roll, pitch, yaw), atol=1e-12)
        assert pose["frame_id"] == "world"
        stamp = pose["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == 1000 * state["stamp_us"]
    transforms = [m.json()["transforms"][0] for m in topics[f"cotransport/{robot}/state/tf"]]
    assert {t["child_frame_id"] for t in transforms} == {f"{robot}/base_link"}
    # the links put the model's gripper where the robot side measured the EE
    links = [m.json()["transforms"] for m in topics[f"cotransport/{robot}/state/links"]]
    for state, frames in zip(states, links, strict=True):
        gripper = chain_to_world("gripper_link", frames)
        x, y, z, roll, pitch, yaw = state["ee_pose"][0]
        assert np.allclose(gripper[:3, 3], [x, y, z], atol=1e-9)
        assert np.allclose(gripper[:3, :3], rotation_rpy(roll, pitch, yaw), atol=1e-9)


def test_api_recording_holds_every_message_of_the_run(api: ApiServer, listener: Listener) -> None:
    started_ns = time.time_ns()
    run_id = api.submit(algorithms=["PO-HU", "NPO-HU"], n_points=SHORT, recording=True)
    run = api.wait(run_id)
    assert run["state"] == "finished"
    events = f"cotransport/{ROBOT}/events"
    assert wait_until(lambda: len(listener.payloads(events)) >= SHORT + 1, 30.0)  # the last
    ended_ns = time.time_ns()
    names = [a["name"] for a in api.client.get(f"/runs/{run_id}/artifacts").json()["artifacts"]]
    assert "recording.mcap" in names
    response = api.client.get(f"/runs/{run_id}/artifacts/recording.mcap")
    assert response.status_code == 200
    path = Path(api.log_path.parent / "downloaded.mcap")
    path.write_bytes(response.content)

    messages = read_messages(path)  # complete and indexed: the summary is there
    same_as_ours(path, messages)  # and Foxglove's own reader reads the same
    topics = by_topic(messages)
    for name in KIND_OF_SEGMENT:  # exactly what was published, in order
        key = f"cotransport/{ROBOT}/{name}"
        assert [m.data for m in topics.get(key, [])] == published(listener, key), key
    T = SHORT  # and that is, from first principles (both trials in one batch, one frame a step):
    assert len(topics[f"cotransport/{ROBOT}/state"]) == T
    assert len(topics[f"cotransport/{ROBOT}/human"]) == T
    assert len(topics[f"cotransport/{ROBOT}/horizon"]) == T
    commands = topics[f"cotransport/{ROBOT}/command"]
    assert len(commands) == T  # one a step, then the final one that ends the run
    assert [bool(m.json().get("final")) for m in commands] == [False] * (T - 1) + [True]
    assert len(topics[f"cotransport/{ROBOT}/events"]) == T + 1  # started, steps, finished
    assert {len(m.json()["theta"]) for m in topics[f"cotransport/{ROBOT}/state"]} == {2}
    for suffix in FOXGLOVE_CHANNELS:
        source = suffix.split("/")[0]
        assert len(topics[f"cotransport/{ROBOT}/{suffix}"]) == len(
            topics[f"cotransport/{ROBOT}/{source}"]
        )
    for suffix in ("events/step", "events/chosen", "events/candidates"):
        assert len(topics[f"cotransport/{ROBOT}/{suffix}"]) == T - 1, suffix
    log = [m.json()["message"] for m in topics[f"cotransport/{ROBOT}/events/log"]]
    assert [line.split()[-1] for line in log] == ["started", "steps"]  # "... after T-1 steps"
    check_typed(messages, ROBOT)
    # the schema records hold the project's schemas, inlined, and Foxglove's by their names
    schemas = {s.name: s for s in recover_messages(path).schemas.values()}
    documents = schema_documents()
    assert set(schemas) == {m.schema for m in messages}
    assert set(schemas) >= {*FOXGLOVE_CHANNELS.values(), "robot_state", "run_event", "command"}
    for name, record in schemas.items():
        assert record.encoding == "jsonschema"
        assert json.loads(record.data) == documents[name]
    for recorded in topics.values():  # Unix-epoch nanoseconds, in order
        times = [m.log_time_ns for m in recorded]
        assert times == sorted(times)
        assert started_ns <= times[0] <= times[-1] <= ended_ns


def recorder_log(stack: Stack, name: str) -> str:
    return (stack.log_dir / f"{name}.log").read_text(errors="replace")


def streamed(path: Path, topic: str) -> int:
    """How many messages of ``topic`` a recording being written holds so far."""
    try:
        return sum(m.topic == topic for m in recover_messages(path).messages)
    except (OSError, McapError):  # not there yet, or not even its header
        return 0


def start_recorder(stack: Stack, name: str, robot: str, out: Path) -> None:
    stack.start(
        name, "cotransport.services.recorder", "record",
        "--robot", robot, "--out", str(out), "--flush-interval", "0.2",
    )  # fmt: skip
    end = time.monotonic() + 60
    while "recording" not in recorder_log(stack, name):
        assert time.monotonic() < end, recorder_log(stack, name)
        assert stack.processes[name].poll() is None, recorder_log(stack, name)
        time.sleep(0.05)
    time.sleep(0.5)  # its subscription reaches the router


@pytest.fixture
def planner(stack: Stack) -> Iterator[Planner]:
    p = Planner(stack.endpoint)
    assert p.pool.wait_for(2, 30.0)
    yield p
    p.close()


def test_recorder_service_stopped_normally(
    stack: Stack, planner: Planner, listener: Listener, tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    start_recorder(stack, "recorder-term", ROBOT, out)
    result = planner.run(robot=ROBOT, trajectory="B", variant="PO-HU", n_points=SHORT)
    assert result.steps == SHORT - 1
    # the recorder streams its file (flushed every 0.2 s): stopped once the run's last event
    # is in it, what is checked below is what the recorder did, not how fast it was
    assert wait_until(lambda: streamed(out, f"cotransport/{ROBOT}/events") >= SHORT + 1, 30.0)
    stack.kill("recorder-term", signal.SIGTERM)
    assert stack.processes["recorder-term"].returncode == 0, recorder_log(stack, "recorder-term")

    messages = read_messages(out)
    topics = by_topic(messages)
    for name in KIND_OF_SEGMENT:
        key = f"cotransport/{ROBOT}/{name}"
        assert [m.data for m in topics.get(key, [])] == published(listener, key), key
    assert len(topics[f"cotransport/{ROBOT}/state"]) == SHORT
    assert len(topics[f"cotransport/{ROBOT}/events"]) == SHORT + 1
    check_typed(messages, ROBOT)
    recovered = recover_messages(out)
    assert recovered.complete
    assert sorted(recovered.messages) == sorted(messages)  # streamed, the same file
    same_as_ours(out, messages)


def test_a_recorder_that_cannot_write_says_so(
    stack: Stack, planner: Planner, tmp_path: Path
) -> None:
    """A full disk (``/dev/full``: every write fails with ENOSPC) must not pass for a
    recording: the recorder logs it and exits 1, the run itself is not disturbed."""
    start_recorder(stack, "recorder-full", ROBOT, Path("/dev/full"))
    result = planner.run(robot=ROBOT, trajectory="B", variant="PO-HU", n_points=SHORT)
    assert result.steps == SHORT - 1
    failed = "recorder cannot write /dev/full"
    assert wait_until(lambda: failed in recorder_log(stack, "recorder-full"), 30.0)
    stack.kill("recorder-full", signal.SIGTERM)
    log = recorder_log(stack, "recorder-full")
    assert stack.processes["recorder-full"].returncode == 1, log
    assert "recorder cannot write /dev/full" in log
    assert "No space left on device" in log


def test_a_writer_behind_the_bus_leaves_samples_out_and_counts_them(
    stack: Stack, tmp_path: Path
) -> None:
    """The writer stalls (a disk that stops answering) while 400 samples of 1 KB arrive: the
    queue holds at most its bound, the rest is counted in ``dropped``, and what was queued
    is written once the disk answers again."""
    n, size, bound = 400, 1024, 64 * 1024
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        recorder = SessionRecorder(
            session, "cotransport/flood/**", tmp_path / "behind.mcap", max_queued_bytes=bound
        )
        disk = threading.Event()
        write = recorder.recorder.write

        def stalled(*args: Any) -> bool:  # the recorder's write, after the disk answers
            disk.wait(30)
            return write(*args)

        recorder.recorder.write = stalled  # type: ignore[method-assign,assignment]
        publisher = session.declare_publisher(
            "cotransport/flood/x", congestion_control=zenoh.CongestionControl.BLOCK
        )
        time.sleep(0.5)  # the subscription reaches the router
        for i in range(n):
            publisher.put(json.dumps({"i": i, "pad": "x" * (size - 20)}))
        arrived = lambda: recorder.received + recorder._queue.qsize() + recorder.dropped  # noqa: E731
        end = time.monotonic() + 10
        while arrived() < n and time.monotonic() < end:
            time.sleep(0.05)
        disk.set()
        publisher.undeclare()
        recorder.close()
    written = read_messages(tmp_path / "behind.mcap")
    print(f"{len(written)} written, {recorder.dropped} left out of {n}")
    assert recorder.dropped + recorder.received == n
    assert recorder.dropped >= n - bound // size - 1  # the queue never held more than the bound
    assert len(written) == recorder.received
    # the first ones, in order; the writer took one sample before it stalled, and if it took
    # it after the queue had filled, the room it left went to one later sample
    ids = [m.json()["i"] for m in written]
    assert ids == sorted(ids)
    assert ids[:-1] == list(range(len(ids) - 1))


def test_recorder_service_killed_mid_run(
    stack: Stack, planner: Planner, listener: Listener, tmp_path: Path
) -> None:
    out = tmp_path / "killed.mcap"
    start_recorder(stack, "recorder-kill", ROBOT, out)
    outcome: dict[str, Any] = {}
    runner = threading.Thread(
        target=lambda: outcome.update(
            result=planner.run(robot=ROBOT, variant="PO-HU", clock="realtime", n_points=SHORT)
        )
    )  # 6 s on the wall clock
    runner.start()
    time.sleep(3.0)
    assert runner.is_alive(), "the run ended before the recorder was killed"
    stack.kill("recorder-kill", signal.SIGKILL)
    killed_at = time.monotonic()
    runner.join(120)
    assert outcome["result"].steps == SHORT - 1

    with pytest.raises(McapError):
        read_messages(out)  # no summary, no footer: the writer never finished
    recovered = recover_messages(out)
    assert not recovered.complete
    assert recovered.messages, "nothing recovered"
    topics = by_topic(recovered.messages)
    for name in KIND_OF_SEGMENT:
        key = f"cotransport/{ROBOT}/{name}"
        heard = published(listener, key)
        kept = [m.data for m in topics.get(key, [])]
        assert kept == heard[: len(kept)], key  # a prefix of what was published
        # everything well before the kill is there (the recorder flushes every 0.2 s)
        with listener._lock:
            early = sum(t < killed_at - 1.5 for _, t in listener.samples[key])
        assert len(kept) >= early, (key, len(kept), early)
    assert len(topics[f"cotransport/{ROBOT}/state"]) >= 10  # of the 30 published by then
    for message in recovered.messages:
        json.loads(message.data)

    fixed = tmp_path / "fixed.mcap"
    assert repair(out, fixed) == len(recovered.messages)
    assert sorted(read_messages(fixed)) == sorted(recovered.messages)
    same_as_ours(fixed, read_messages(fixed))  # the repaired file opens in Foxglove


def test_a_burst_on_a_recorded_key_does_not_starve_the_run(api: ApiServer, stack: Stack) -> None:
    """30,000 puts of 7 bytes on a made-up key of the recorded robot, during a recorded
    realtime run: the recording's intake is its own, and the run goes on to its end."""
    run_id = api.submit(algorithms=["PO-HU"], trials=1, n_points=60, clock="realtime",
                        recording=True)  # fmt: skip
    api.wait(run_id, lambda r: r["progress"]["steps_done"] >= 5 or r["state"] in TERMINAL)
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        publisher = session.declare_publisher(f"cotransport/{ROBOT}/q0")
        for _ in range(30_000):
            publisher.put(b"garbage")
        publisher.undeclare()
    run = api.wait(run_id)
    assert run["state"] == "finished", run["error"]
    assert run["progress"]["steps_done"] == 59


def made_up_channels(path: Path) -> int:
    """Channels of made-up keys in the file so far (what the recorder has flushed)."""
    channels = recover_messages(path).channels.values()
    return sum("/made-up-" in c.topic for c in channels)


def test_made_up_keys_do_not_take_the_runs_channels(
    stack: Stack, planner: Planner, tmp_path: Path
) -> None:
    """300 made-up keys first fill the channels of keys of no known kind; the run's own keys
    (state, command...) have a budget apart and are all recorded."""
    out = tmp_path / "crowded.mcap"
    start_recorder(stack, "recorder-crowded", ROBOT, out)
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        for i in range(300):
            session.put(f"cotransport/{ROBOT}/made-up-{i}", b"{}")
    end = time.monotonic() + 60
    while not (out.exists() and made_up_channels(out) >= MAX_CHANNELS):  # all taken
        assert time.monotonic() < end, recorder_log(stack, "recorder-crowded")
        time.sleep(0.1)
    result = planner.run(robot=ROBOT, trajectory="B", variant="PO-HU", n_points=SHORT)
    assert result.steps == SHORT - 1
    time.sleep(0.5)  # the run's last messages reach the recorder
    stack.kill("recorder-crowded", signal.SIGTERM)
    log = recorder_log(stack, "recorder-crowded")
    assert stack.processes["recorder-crowded"].returncode == 0, log
    messages = read_messages(out)
    topics = by_topic(messages)
    assert made_up_channels(out) == MAX_CHANNELS
    assert len(topics[f"cotransport/{ROBOT}/state"]) == SHORT
    assert len(topics[f"cotransport/{ROBOT}/command"]) >= SHORT - 1
    assert len(topics[f"cotransport/{ROBOT}/state/ee_pose"]) == SHORT
    check_typed([m for m in messages if "/made-up-" not in m.topic], ROBOT)


def test_a_flood_of_distinct_keys_still_ends_in_a_readable_file(
    stack: Stack, tmp_path: Path
) -> None:
    """200,000 distinct made-up keys, then SIGTERM: every rejection is counted at a constant
    cost, the recorder closes within its grace period (status 0) and its file opens in our
    reader and in Foxglove's."""
    out = tmp_path / "flood.mcap"
    start_recorder(stack, "recorder-flood", ROBOT, out)
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        for i in range(200_000):
            session.put(f"cotransport/{ROBOT}/k{i}", b"{}")
    stack.kill("recorder-flood", signal.SIGTERM)
    log = recorder_log(stack, "recorder-flood")
    assert stack.processes["recorder-flood"].returncode == 0, log[-2000:]
    assert " rejected, " in next(line for line in log.splitlines() if " recorded " in line)
    messages = read_messages(out)
    assert len({m.topic for m in messages}) <= MAX_CHANNELS
    assert foxglove_read(out)["parsed"] == len(messages)


def test_tiny_samples_are_bounded_by_count(stack: Stack, tmp_path: Path) -> None:
    """Empty or two-byte samples do not escape the queue's bound: it counts samples as well
    as bytes, so a stalled writer holds at most ``max_queued_samples`` of them."""
    n, bound = 2000, 100
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        recorder = SessionRecorder(
            session, "cotransport/tiny/**", tmp_path / "tiny.mcap", max_queued_samples=bound
        )
        disk = threading.Event()
        write = recorder.recorder.write

        def stalled(*args: Any) -> bool:  # the recorder's write, after the disk answers
            disk.wait(60)
            return write(*args)

        recorder.recorder.write = stalled  # type: ignore[method-assign,assignment]
        publisher = session.declare_publisher(
            "cotransport/tiny/x", congestion_control=zenoh.CongestionControl.BLOCK
        )
        time.sleep(0.5)  # the subscription reaches the router
        for i in range(n):
            publisher.put(b"{}" if i % 2 else b"")
        end = time.monotonic() + 60
        while recorder.dropped < n - bound - 1 and time.monotonic() < end:
            time.sleep(0.05)
        disk.set()
        publisher.undeclare()
        recorder.close()
    print(f"{recorder.received} written or refused, {recorder.dropped} left out of {n}")
    assert recorder.dropped >= n - bound - 1  # the queue never held more than the bound
    assert recorder.dropped + recorder.received == n
