"""The wire contract: example messages of every kind against the schemas, frames' layout."""

from __future__ import annotations

import json
import re
import struct
from typing import Any

import jsonschema
import numpy as np
import pytest

from cotransport.numerics.trajectories import MAX_PATH_POINTS
from cotransport.spec import RunSpec
from cotransport.wire import frames
from cotransport.wire.frames import LAYOUTS
from cotransport.wire.messages import (
    KINDS,
    MAX_BYTES_OF,
    MAX_JSON_NODES,
    MAX_PAYLOAD_BYTES,
    BadMessage,
    Contract,
    load_schemas,
    parse_json,
)

SPEC = RunSpec().model_dump(mode="json")
HEAD = {
    "robot": "fetch0",
    "run_id": "run-1",
    "step": 3,
    "stamp_us": 1_700_000_000_000_000,
    "lanes": 2,
}
POSE = [0.92, 0.0, 0.91, 0.0, 0.0, 0.0]
BAD_PROBLEM = {"kappa": 1.0, "dt_s": 0, "score_error": "candidate"}
#: Framed kinds: the header and the arrays in layout order.
FRAMED: dict[str, tuple[dict[str, Any], list[tuple[str, np.ndarray]]]] = {
    "robot_state": (
        HEAD,
        [
            ("base_xy", np.array([[0.1, -0.2], [0.0, 0.0]])),
            ("theta", np.tile([0.0, 0.0, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0], (2, 1))),
            ("ee_pose", np.tile(POSE, (2, 1))),
            ("u_executed", np.full((2, 9), 0.1)),
        ],
    ),
    "human_observation": (HEAD, [("pose", np.tile(POSE, (2, 1)))]),
    "command": (HEAD, [("u", np.full((2, 9), 0.1))]),
    "reference_horizon": ({**HEAD, "horizon": 8}, [("poses", np.tile(POSE, (2, 9, 1)))]),
    "candidate_request": (
        {
            "request_id": "r1",
            "problems": [{"kappa": 1.0, "dt_s": 0.1, "score_error": "candidate"}],
            "blocks": [{"problem": 0, "trials": 2, "candidates": 6, "horizon": 3}],
        },
        [
            ("p0.Q", np.eye(6)),
            ("p0.R", np.eye(9)),
            ("p0.Sigma", 0.4 * np.diag([0.015, 0.025, 0.015]) ** 2),
            ("b0.candidates", np.zeros((2, 6, 8))),
            ("b0.base_xy", np.zeros((2, 2))),
            ("b0.theta0", np.zeros((2, 8))),
            ("b0.r_horizon", np.tile(POSE, (2, 4, 1))),
        ],
    ),
    "candidate_reply": (
        {
            "request_id": "r1",
            "worker": "w0",
            "elapsed_us": 40.5,
            "blocks": [{"trials": 1, "candidates": 3}],
        },
        [("b0.costs", np.array([[1.0, np.inf, 2.0]]))],
    ),
}
#: JSON kinds: the message.
EXAMPLES: dict[str, dict[str, Any]] = {
    "run_setup": {
        "robot": "fetch0",
        "run_id": "run-1",
        "trials": [2, 3],
        "spec": RunSpec(trajectory="B", q=0.7, seed=1, backend="mujoco", n_points=100).model_dump(
            mode="json"
        ),
    },
    "setup_reply": {"ok": True, "service": "sim", "n_points": 500, "lanes": 2},
    "run_event": {
        "robot": "fetch0",
        "run_id": "run-1",
        "kind": "step",
        "stamp_us": 1,
        "step": 4,
        "lanes": 2,
        "tick_us": 800.0,
        "sources": {"w0": 20, "local": 2},
        "plan_us": 3100.0,
        "cost": 0.25,
        "base_xy": [0.1, -0.2],
        "chosen": [0.0, 0.1, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0],
        "candidates": [[0.0, 0.0, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0]],
        "costs": [0.3],
    },
    "estop": {"robot": "fetch0", "engaged": True, "stamp_us": 1, "reason": "operator"},
    "handle_pose": {
        "robot": "fetch0",
        "stamp_us": 1,
        "frame": "world",
        "position": [1.0, 0.0, 0.9],
        "orientation": [0.0, 0.0, 0.0, 1.0],
    },
    "error_reply": {"ok": False, "service": "w0", "error": "bad candidate_request message: $"},
}


@pytest.fixture(scope="module")
def contract() -> Contract:
    return Contract()


def frame(kind: str, header: dict[str, Any] | None = None, **arrays: np.ndarray) -> bytes:
    """An example frame, with fields or arrays changed (not validated on the way out)."""
    head, layout = FRAMED[kind]
    data = [(name, arrays.get(name.replace(".", "_"), a)) for name, a in layout]
    return frames.pack({**head, **(header or {})}, data, lambda h: json.dumps(h).encode())


def test_schemas_are_valid_draft7() -> None:
    for schema in load_schemas().values():
        jsonschema.Draft7Validator.check_schema(schema)
    assert set(FRAMED) | set(EXAMPLES) == set(KINDS)
    assert set(FRAMED) == set(LAYOUTS)


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_json_examples_pass_both_validators(contract: Contract, kind: str) -> None:
    message = EXAMPLES[kind]
    jsonschema.validate(message, load_schemas()[kind])
    payload = contract.encode(kind, message)
    assert contract.decode(kind, payload) == json.loads(payload)


@pytest.mark.parametrize("kind", sorted(FRAMED))
def test_frames_round_trip_and_headers_pass_both_validators(contract: Contract, kind: str) -> None:
    head, layout = FRAMED[kind]
    payload = contract.encode_frame(kind, head, layout)
    decoded = contract.decode_frame(kind, payload)
    jsonschema.validate(decoded.header, load_schemas()[kind])
    assert [name for name, _ in layout] == list(decoded.arrays)
    for name, array in layout:
        np.testing.assert_array_equal(decoded.arrays[name], array)
        assert not decoded.arrays[name].flags.writeable  # views of the payload, no copy
    header_length = struct.unpack_from("<I", payload, 4)[0]
    assert (8 + header_length + (-(8 + header_length) % 8)) % 8 == 0  # arrays 8-aligned


@pytest.mark.parametrize(
    ("kind", "change", "field"),
    [
        ("run_setup", {"spec": {**SPEC, "trajectory": "C"}}, "spec.trajectory"),
        ("run_setup", {"spec": {**SPEC, "clock": "fast"}}, "spec.clock"),
        ("run_setup", {"robot": "a/b"}, "robot"),
        ("run_setup", {"trials": []}, "trials"),
        ("estop", {"stamp_us": -1}, "stamp_us"),
        ("run_event", {"kind": "step", "step": -1}, "step"),
        ("run_event", {"candidates": [[0.0] * 7]}, "candidates[0]"),
        ("run_event", {"costs": [0.1] * 17}, "costs"),
    ],
)
def test_bad_fields_are_named(
    contract: Contract, kind: str, change: dict[str, Any], field: str
) -> None:
    payload = json.dumps({**EXAMPLES[kind], **change}).encode()
    with pytest.raises(BadMessage) as info:
        contract.decode(kind, payload)
    assert info.value.field == field
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(json.loads(payload), load_schemas()[kind])


@pytest.mark.parametrize(
    ("kind", "header", "arrays", "field"),
    [
        ("robot_state", {"robot": "a/b"}, {}, "robot"),
        ("command", {"step": -2}, {}, "step"),  # -1 asks for state 0 again
        ("command", {"lanes": 3}, {}, "arrays"),  # the arrays say 2
        ("robot_state", {}, {"theta": np.zeros((2, 7))}, "arrays[1][1][1]"),  # 8 joints
        ("reference_horizon", {"horizon": 9}, {}, "arrays"),
        ("command", {}, {"u": np.full((2, 9), np.nan)}, "u"),
        ("command", {}, {"u": np.full((2, 9), np.inf)}, "u"),
        ("candidate_reply", {}, {"b0_costs": np.array([[1.0, np.nan, 2.0]])}, "b0.costs"),
        ("candidate_reply", {}, {"b0_costs": np.array([[1.0, -np.inf, 2.0]])}, "b0.costs"),
        ("candidate_request", {"problems": [BAD_PROBLEM]}, {}, "problems[0].dt_s"),
    ],
)
def test_bad_frames_are_named(
    contract: Contract, kind: str, header: dict[str, Any], arrays: dict[str, Any], field: str
) -> None:
    with pytest.raises(BadMessage) as info:
        contract.decode_frame(kind, frame(kind, header, **arrays))
    assert info.value.field == field


def test_missing_and_extra_fields(contract: Contract) -> None:
    head = dict(HEAD)
    del head["step"]
    with pytest.raises(BadMessage, match="step"):
        contract.decode_frame("command", frames.pack(head, FRAMED["command"][1], _dumps))
    with pytest.raises(BadMessage):
        contract.decode_frame("command", frame("command", {"x": 1}))
    with pytest.raises(BadMessage):
        contract.decode("estop", json.dumps({**EXAMPLES["estop"], "x": 1}).encode())


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_never_pass(contract: Contract, token: str) -> None:
    text = json.dumps(EXAMPLES["run_event"]).replace("800.0", token, 1)
    with pytest.raises(BadMessage) as info:
        contract.decode("run_event", text.encode())
    assert info.value.field == "$"
    with pytest.raises(BadMessage, match="non-finite"):
        contract.encode("run_event", {**EXAMPLES["run_event"], "tick_us": float("nan")})


def test_size_and_syntax(contract: Contract) -> None:
    good = frame("command")
    truncated = good[:-8]
    longer = good + b"\0" * 8
    bad_magic = b"CTF2" + good[4:]
    huge_header = good[:4] + struct.pack("<I", 10**6) + good[8:]
    for payload in (b"", b"{", b"\xff", b"x" * (MAX_PAYLOAD_BYTES + 1), truncated, longer,
                    bad_magic, huge_header, json.dumps(HEAD).encode()):  # fmt: skip
        with pytest.raises(BadMessage):
            contract.decode_frame("command", payload)
    assert contract.rejected["command"] >= 9


class Unreadable:
    """A payload that fails the test if anything copies it (only its size may be asked)."""

    def __init__(self, size: int) -> None:
        self.size = size

    def __len__(self) -> int:
        return self.size

    def __bytes__(self) -> bytes:
        raise AssertionError("an oversized payload was copied")


@pytest.mark.parametrize("kind", sorted(MAX_BYTES_OF))
def test_small_kinds_are_refused_by_size_unread(contract: Contract, kind: str) -> None:
    longest = {
        "estop": {**EXAMPLES["estop"], "reason": "\U0001f6d1" * 500, "authority": "a" * 64},
        "handle_pose": {**EXAMPLES["handle_pose"], "frame": "\U0001f6d1" * 256},
    }[kind]
    largest = json.dumps({**longest, "robot": "r" * 64}).encode()  # every character escaped
    before = contract.rejected[kind]
    assert contract.decode(kind, contract.take(kind, largest)) is not None
    with pytest.raises(BadMessage, match=f"over {MAX_BYTES_OF[kind]}"):
        contract.take(kind, Unreadable(MAX_BYTES_OF[kind] + 1))
    with pytest.raises(BadMessage, match="over"):
        contract.take("command", Unreadable(frames.max_frame_bytes("command", 1) + 1), 1000)
    assert contract.rejected[kind] == before + 1


def test_a_message_of_too_many_nodes_is_refused_before_it_is_read() -> None:
    """``json.loads`` builds strings, arrays and objects in C without letting another thread
    run: a large message holding more of them than any legal one is refused by a scan."""
    for unit in (b"[],", b'"",', b"{},"):
        with pytest.raises(ValueError, match=f"over {MAX_JSON_NODES}"):
            parse_json(b"[" + unit * (MAX_PAYLOAD_BYTES // 3))
    small = b"[" + b"[]," * 20_000 + b"[]]"  # below 64 KB: read whatever it holds
    assert len(parse_json(small)) == 20_001


def with_member_twice(text: bytes) -> bytes:
    """A JSON object's text with its first member given again, last (another value)."""
    first = next(iter(json.loads(text)))
    return text[:-1] + b"," + json.dumps({first: None})[1:].encode()


@pytest.mark.parametrize("kind", sorted(FRAMED))
def test_a_member_given_twice_is_refused_in_every_header(contract: Contract, kind: str) -> None:
    """``json.loads`` alone keeps the second of two equal names, other parsers the first or
    neither: a header that names ``request_id`` (or any member) twice is refused, so every
    reader of a frame reads the same one."""
    head, layout = FRAMED[kind]
    payload = contract.encode_frame(kind, head, layout)
    text, offset = frames.split(payload)
    twice = with_member_twice(text)
    pad = b"\0" * (-(8 + len(twice)) % 8)
    forged = frames.PREFIX.pack(frames.MAGIC, len(twice)) + twice + pad + payload[offset:]
    assert contract.decode_frame(kind, payload).header == json.loads(text)
    with pytest.raises(BadMessage, match="given twice"):
        contract.decode_frame(kind, forged)


def test_a_member_given_twice_is_refused_in_every_message(contract: Contract) -> None:
    for kind, message in EXAMPLES.items():
        payload = contract.encode(kind, message)
        with pytest.raises(BadMessage, match="given twice"):
            contract.decode(kind, with_member_twice(payload))
    with pytest.raises(ValueError, match="'a' given twice"):
        parse_json(b'{"b": {"a": 1, "c": 2, "a": 1}}')  # nested, even with the same value


def test_the_largest_legal_setup_is_taken(contract: Contract) -> None:
    rows = [[0.001 * i + 1e-12, 0.0, 0.0, 0.0, 0.0, 1e-9] for i in range(MAX_PATH_POINTS)]
    spec = RunSpec(path=rows, human="recorded", human_recording=rows, n_points=MAX_PATH_POINTS)
    setup = {
        "robot": "r" * 64,
        "run_id": "x" * 128,
        "trials": list(range(10_000)),
        "spec": spec.model_dump(mode="json"),
    }
    assert contract.decode("run_setup", contract.encode("run_setup", setup))["trials"][-1] == 9999


def test_plus_infinity_is_a_cost(contract: Contract) -> None:
    decoded = contract.decode_frame("candidate_reply", frame("candidate_reply"))
    assert np.isinf(decoded.arrays["b0.costs"][0, 1])


def _dumps(header: dict[str, Any]) -> bytes:
    return json.dumps(header).encode()


def _nodes(node: Any, path: str = "$") -> Any:
    if isinstance(node, dict):
        yield path, node
        for key, value in node.items():
            yield from _nodes(value, f"{path}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _nodes(value, f"{path}/{i}")


def test_schemas_bound_everything_a_receiver_holds() -> None:
    """Every integer has bounds that a double holds exactly, every string and array a
    length, every object its fields: what a receiver refuses is written in the schema."""
    safe = 2**53 - 1
    unbounded = []
    for kind, schema in load_schemas().items():
        for path, node in _nodes(schema):
            kinds = node.get("type")
            kinds = kinds if isinstance(kinds, list) else [kinds]
            if "integer" in kinds and not (
                -safe <= node.get("minimum", -(2**64)) and node.get("maximum", 2**64) <= safe
            ):
                unbounded.append((kind, path, "integer bounds"))
            anchored = re.fullmatch(r"\^[^*+]*\$", node.get("pattern", ""))  # ^[a-z]{1,64}$
            if "string" in kinds and not ({"maxLength", "enum", "const"} & set(node) or anchored):
                unbounded.append((kind, path, "string length"))
            if "array" in kinds and "maxItems" not in node:
                unbounded.append((kind, path, "array length"))
            if "object" in kinds and not (
                node.get("additionalProperties") is False or "maxProperties" in node
            ):
                unbounded.append((kind, path, "object fields"))
    assert not unbounded, unbounded
