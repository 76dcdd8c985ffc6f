"""A flood of bad messages on every key a service listens to, during a run."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from cotransport.apps.stack import Stack
from cotransport.runtime import zenoh_config
from cotransport.wire import frames, keys
from cotransport.wire.messages import MAX_PAYLOAD_BYTES

from .helpers import Background, Hold, Planner, in_process_cost, wait_until

ROBOT = "fetch0"
HEAD = {"robot": ROBOT, "run_id": "intruder", "step": 1, "stamp_us": 1}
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
        text.replace("0]", f"{10**400}]", 1).encode(),  # an integer no array can hold
        json.dumps({**valid, "stamp_us": 2**64}).encode(),
        b"\xef\xbb\xbf" + text.encode(),  # UTF-8 with a byte-order mark
        text.encode("utf-16"),
        b"[" * 20_000 + b"]" * 20_000,  # deeper than any parser recurses
    ]
    # frames whose header holds integers no receiver could store
    arrays = [(k, np.array([v], dtype=np.float64)) for k, v in valid.items() if isinstance(v, list)]
    header = {k: v for k, v in valid.items() if not isinstance(v, list)} | {"lanes": 1}
    for field, value in (("stamp_us", 10**400), ("step", 2**64), ("lanes", -(2**63) - 1)):
        bad.append(frames.pack({**header, field: value}, arrays, lambda h: json.dumps(h).encode()))
    return bad


def last_summary(path: Path) -> dict[str, int]:
    """The counts of a service's last "messages rejected: kind n, ..." line."""
    lines = [line for line in path.read_text().splitlines() if "messages rejected:" in line]
    assert lines, path.read_text()[-2000:]
    counts = lines[-1].split("messages rejected:", 1)[1].strip()
    if counts == "none":
        return {}
    return {kind: int(n) for kind, n in (item.rsplit(" ", 1) for item in counts.split(", "))}


def test_a_thousand_bad_messages_change_nothing(stack: Stack, planner: Planner) -> None:
    spec: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 6, "n_points": 400}
    hold = Hold(at=3)  # the run is held at step 3 (live, listening) while the flood goes on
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
        runner = Background(planner.run, on_step=hold, **spec)
        assert hold.reached.wait(60)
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
        rejected = planner.contract.rejected  # all arrived (the run listening), then it goes on
        kinds = {"robot_state": "state", "human_observation": "human"}
        kinds["reference_horizon"] = "horizon"
        assert wait_until(lambda: all(rejected[k] >= sent[n] for k, n in kinds.items()), 30.0)
        hold.release()
        runner.join(120)

    total = sum(sent.values()) + sum(query_errors.values())
    assert total >= 1000
    n_queries = 8 * len(bad_queries)
    assert query_errors == dict.fromkeys(targets, n_queries)  # every bad query refused

    # the run was not disturbed: same numbers, every step in time
    assert runner.error is None, runner.error
    result = runner.result
    assert abs(result.cost_total - in_process_cost(spec)) <= 1e-9 * result.cost_total
    assert result.deadline_misses == 0

    # every bad message was rejected, counted and logged where it arrived
    rejected = planner.contract.rejected
    assert rejected["robot_state"] == sent["state"]
    assert rejected["human_observation"] == sent["human"]
    assert rejected["reference_horizon"] == sent["horizon"]
    assert sorted(stack.alive()) == sorted(stack.processes)  # nobody crashed
    # each service counts what it refused, logs at most 10 lines a second of it, and says
    # the counts when it stops
    stack.stop()
    summary = {n: last_summary(stack.log_dir / f"{n}.log") for n in ("sim", "predictor", "worker0")}
    assert summary["sim"]["command"] == sent["command"]
    assert summary["sim"]["run_setup"] == n_queries
    assert summary["predictor"]["human_observation"] == sent["human"]
    assert summary["predictor"]["run_setup"] == n_queries
    assert summary["worker0"]["candidate_request"] == n_queries
    for name in ("sim", "predictor", "worker0"):
        lines = sum("bad " in line for line in (stack.log_dir / f"{name}.log").open())
        assert lines < sum(summary[name].values())  # rate-limited
