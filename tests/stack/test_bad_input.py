"""A flood of bad messages on every key a service listens to, during a run."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from cotransport.apps.stack import Stack
from cotransport.runtime import zenoh_config
from cotransport.wire import keys
from cotransport.wire.messages import MAX_PAYLOAD_BYTES

from .helpers import Planner, in_process_cost

ROBOT = "fetch0"
HEAD = {"robot": ROBOT, "run_id": "intruder", "step": 1, "stamp_ns": 1}
VALID = {
    "state": {
        **HEAD,
        "base_xy": [0, 0],
        "theta": [0] * 8,
        "ee_pose": [0] * 6,
        "u_executed": [0] * 9,
    },
    "human": {**HEAD, "pose": [0] * 6},
    "horizon": {**HEAD, "poses": [[0] * 6] * 4},
    "command": {**HEAD, "u": [0] * 9},
}


def malformed(valid: dict[str, Any]) -> list[bytes]:
    """Ways to break a message: syntax, shapes, types, non-finite numbers, size, fields."""
    array_field = next(k for k, v in valid.items() if isinstance(v, list))
    text = json.dumps(valid)
    bad = [
        b"",
        b"{not json",
        b"[1, 2, 3]",
        b"\xff\xfe\x00",
        json.dumps({"robot": ROBOT}).encode(),
        json.dumps({**valid, array_field: valid[array_field][:1]}).encode(),
        json.dumps({**valid, array_field: "zero"}).encode(),
        json.dumps({**valid, "step": -1}).encode(),
        json.dumps({**valid, "extra": 1}).encode(),
        json.dumps({**valid, "robot": "other robot!"}).encode(),
        text.replace("0]", "NaN]", 1).encode(),
        text.replace("0]", "Infinity]", 1).encode(),
        text.replace("0]", "1e999]", 1).encode(),
    ]
    return bad


def count_lines(path: Path, needle: str, expected: int, timeout_s: float = 15.0) -> int:
    """Lines of a service's log holding ``needle``, once they reach ``expected`` or the
    time is up: each service works through its own backlog of the flood after the run."""
    deadline = time.monotonic() + timeout_s
    while True:
        count = sum(needle in line for line in path.read_text(errors="replace").splitlines())
        if count >= expected or time.monotonic() > deadline:
            return count
        time.sleep(0.2)


def test_a_thousand_bad_messages_change_nothing(stack: Stack, planner: Planner) -> None:
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 6, "n_points": 400}
    outcome: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: outcome.update(result=planner.run(**spec)))
    sent: dict[str, int] = dict.fromkeys(VALID, 0)
    query_errors = {"robot_setup": 0, "predictor_setup": 0, "evaluate": 0}
    key_of = {
        "state": keys.state,
        "human": keys.human,
        "horizon": keys.horizon,
        "command": keys.command,
    }
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as intruder:
        publishers = {  # lossless, so that every message sent must show up as rejected
            name: intruder.declare_publisher(
                key_of[name](ROBOT), congestion_control=zenoh.CongestionControl.BLOCK
            )
            for name in VALID
        }
        runner.start()
        time.sleep(0.5)  # the run is under way and listening
        for _ in range(20):
            for name, valid in VALID.items():
                for payload in malformed(valid):
                    publishers[name].put(payload)
                    sent[name] += 1
            time.sleep(0.02)
        publishers["command"].put(b"x" * (MAX_PAYLOAD_BYTES + 1))  # oversized
        sent["command"] += 1
        bad_queries = malformed(VALID["state"])  # nothing like a setup or a batch
        targets = {
            "robot_setup": keys.robot_setup(ROBOT),
            "predictor_setup": keys.predictor_setup(ROBOT),
            "evaluate": keys.worker_evaluate("w0"),
        }
        for name, key in targets.items():
            for _ in range(8):
                for payload in bad_queries:
                    for reply in intruder.get(key, payload=payload, timeout=5.0):
                        refused = reply.ok is None or b'"ok":false' in reply.ok.payload.to_bytes()
                        query_errors[name] += refused
        runner.join(120)

    total = sum(sent.values()) + sum(query_errors.values())
    assert total >= 1000
    n_queries = 8 * len(bad_queries)
    assert query_errors == dict.fromkeys(targets, n_queries)  # every bad query refused

    # the run was not disturbed: same numbers, every step in time
    result = outcome["result"]
    assert abs(result.cost_total - in_process_cost(spec)) <= 1e-9 * result.cost_total
    assert result.deadline_misses == 0

    # every bad message was rejected, counted and logged where it arrived
    rejected = planner.contract.rejected
    assert rejected["robot_state"] == sent["state"]
    assert rejected["human_observation"] == sent["human"]
    assert rejected["reference_horizon"] == sent["horizon"]
    logs = stack.log_dir
    assert count_lines(logs / "sim.log", "bad command message", sent["command"]) == sent["command"]
    assert (
        count_lines(logs / "predictor.log", "bad human_observation message", sent["human"])
        == sent["human"]
    )
    assert (
        count_lines(logs / "worker0.log", "bad candidate_request message", n_queries) == n_queries
    )
    assert count_lines(logs / "sim.log", "bad run_setup message", n_queries) == n_queries
    assert sorted(stack.alive()) == sorted(stack.processes)  # nobody crashed
