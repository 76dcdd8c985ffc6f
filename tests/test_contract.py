"""The wire contract: example messages of every kind against the schemas."""

from __future__ import annotations

import json
from typing import Any

import jsonschema
import numpy as np
import pytest

from cotransport.spec import RunSpec
from cotransport.wire.messages import (
    KINDS,
    MAX_PAYLOAD_BYTES,
    BadMessage,
    Contract,
    load_schemas,
    pack_array,
    unpack_array,
)

SPEC = RunSpec().model_dump(mode="json")
HEAD = {"robot": "fetch0", "run_id": "run-1", "step": 3, "stamp_ns": 1_700_000_000_000_000_000}
PROBLEM = {
    "Q": pack_array(np.eye(6)),
    "R": pack_array(np.eye(9)),
    "Sigma": pack_array(0.4 * np.diag([0.015, 0.025, 0.015]) ** 2),
    "kappa": 1.0,
    "dt_s": 0.1,
    "score_error": "candidate",
}
EXAMPLES: dict[str, dict[str, Any]] = {
    "robot_state": {
        **HEAD,
        "base_xy": [0.1, -0.2],
        "theta": [0.0, 0.0, -0.6, 0.0, 1.6, 0.0, -1.0, 0.0],
        "ee_pose": [0.92, 0.0, 0.91, 0.0, 0.0, 0.0],
        "u_executed": [0.1] * 9,
    },
    "human_observation": {**HEAD, "pose": [0.92, 0.0, 0.91, 0.0, 0.0, 0.0]},
    "command": {**HEAD, "u": [0.1, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]},
    "reference_horizon": {**HEAD, "poses": [[0.9, 0.0, 0.9, 0.0, 0.0, 0.0]] * 9},
    "candidate_request": {
        "request_id": "r1",
        "problem": PROBLEM,
        "base_xy": pack_array(np.zeros(2)),
        "theta0": pack_array(np.zeros(8)),
        "r_horizon": pack_array(np.tile([0.9, 0.0, 0.9, 0.0, 0.0, 0.0], (4, 1))),
        "candidates": pack_array(np.zeros((6, 8))),
    },
    "candidate_reply": {
        "request_id": "r1",
        "worker": "w0",
        "costs": pack_array(np.array([1.0, np.inf, 2.0])),
        "best": 0,
        "u0": [0.0] * 9,
        "elapsed_us": 40.5,
    },
    "run_setup": {
        "robot": "fetch0",
        "run_id": "run-1",
        "trial": 2,
        "spec": RunSpec(trajectory="B", q=0.7, seed=1, backend="mujoco", n_points=100).model_dump(
            mode="json"
        ),
    },
    "setup_reply": {"ok": True, "service": "sim", "n_points": 500},
    "run_event": {
        "robot": "fetch0",
        "run_id": "run-1",
        "kind": "step",
        "stamp_ns": 1,
        "step": 4,
        "record": {
            "u": [0.0] * 9,
            "theta_bar": [0.0] * 8,
            "best": 3,
            "cost": 12.5,
            "plan_us": 800.0,
            "sources": {"w0": [0, 1, 2], "local": [3]},
            "deadline_met": True,
        },
    },
    "estop": {"robot": "fetch0", "engaged": True, "stamp_ns": 1, "reason": "operator"},
}


@pytest.fixture(scope="module")
def contract() -> Contract:
    return Contract()


def test_schemas_are_valid_draft7() -> None:
    for schema in load_schemas().values():
        jsonschema.Draft7Validator.check_schema(schema)


@pytest.mark.parametrize("kind", KINDS)
def test_examples_pass_both_validators(contract: Contract, kind: str) -> None:
    message = EXAMPLES[kind]
    jsonschema.validate(message, load_schemas()[kind])
    payload = contract.encode(kind, message)
    assert contract.decode(kind, payload) == json.loads(payload)


@pytest.mark.parametrize(
    ("kind", "change", "field"),
    [
        ("robot_state", {"theta": [0.0] * 7}, "theta"),
        ("robot_state", {"robot": "a/b"}, "robot"),
        ("command", {"u": ["x"] * 9}, "u[0]"),
        ("command", {"step": -1}, "step"),
        ("reference_horizon", {"poses": [[0.0] * 6]}, "poses"),
        ("run_setup", {"spec": {**SPEC, "trajectory": "C"}}, "spec.trajectory"),
        ("run_setup", {"spec": {**SPEC, "clock": "fast"}}, "spec.clock"),
        ("candidate_request", {"problem": {**PROBLEM, "dt_s": 0}}, "problem.dt_s"),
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


def test_missing_and_extra_fields(contract: Contract) -> None:
    message = dict(EXAMPLES["command"])
    del message["u"]
    with pytest.raises(BadMessage, match="u"):
        contract.decode("command", json.dumps(message).encode())
    with pytest.raises(BadMessage):
        contract.decode("command", json.dumps({**EXAMPLES["command"], "x": 1}).encode())


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_never_pass(contract: Contract, token: str) -> None:
    text = json.dumps(EXAMPLES["command"]).replace("0.1", token, 1)
    with pytest.raises(BadMessage) as info:
        contract.decode("command", text.encode())
    assert info.value.field == "$"
    with pytest.raises(BadMessage, match="non-finite"):
        contract.encode("command", {**EXAMPLES["command"], "u": [float("nan")] * 9})


def test_size_and_syntax(contract: Contract) -> None:
    for payload in (b"", b"{", b"\xff", b"x" * (MAX_PAYLOAD_BYTES + 1)):
        with pytest.raises(BadMessage):
            contract.decode("command", payload)
    assert contract.rejected["command"] >= 4


def test_bulk_arrays() -> None:
    data = np.random.default_rng(0).normal(size=(5, 8))
    packed = pack_array(data)
    np.testing.assert_array_equal(unpack_array(packed, "k", "candidates", (None, 8)), data)
    with pytest.raises(BadMessage, match="shape"):
        unpack_array(packed, "k", "candidates", (None, 9))
    with pytest.raises(BadMessage, match="bytes"):
        unpack_array({**packed, "shape": [6, 8]}, "k", "candidates", (None, 8))
    with pytest.raises(BadMessage, match="base64"):
        unpack_array({**packed, "base64": "!!!"}, "k", "candidates", (None, 8))
    nan = pack_array(np.full((1, 8), np.nan))
    with pytest.raises(BadMessage, match="non-finite"):
        unpack_array(nan, "k", "candidates", (None, 8))
    inf = pack_array(np.array([np.inf]))
    assert np.isinf(unpack_array(inf, "k", "costs", (1,), allow_inf=True)[0])
