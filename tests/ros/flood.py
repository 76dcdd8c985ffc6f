"""A hostile Zenoh session: floods one of a bridge's keys with the largest payloads it takes.

Run by the tests and ``scripts/bench_bridge_flood.py`` (the project's venv): ``python
flood.py ENDPOINT ROBOT RUN_ID KIND``; it builds its payload, opens its session and prints
``{"ready": true, "bytes": n}``; on a line ``go`` on stdin it floods and prints ``{"flooding":
true}`` after its first message; on ``stop`` (or the end of stdin) it prints ``{"sent": n}``
and exits. Every put goes out as a control message does (blocking, real-time priority,
express): the flood is as urgent as the planner's traffic.

Kinds (``KINDS``): ``<key>-legal`` is the largest message of that key the contract allows,
which the bridge parses whole and refuses late (an old e-stop release; a command of the
run, unsigned; a setup while the robot is busy); ``<key>-huge`` is 19.8 MB the bridge must
refuse unread (a malformed e-stop that is one long array, a command frame, a setup).
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
import zenoh

from cotransport.runtime import zenoh_config
from cotransport.spec import HumanSource, RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract, now_us

HUGE_BYTES = 19_800_000
KINDS = (
    "estop-legal",
    "estop-huge",
    "command-legal",
    "command-huge",
    "setup-legal",
    "setup-huge",
)
#: Setups asked at once (each waits for its reply): the bridge answers them one by one.
SETUPS_IN_FLIGHT = 4


def _huge_array() -> bytes:
    """Malformed JSON that ``json.loads`` reads to its end before it fails: one long array
    of empty arrays, never closed (the slowest to read per byte: about 3 s here)."""
    head = b'{"robot":"fetch0","engaged":true,"stamp_us":1,"pad":['
    return head + b"[]," * ((HUGE_BYTES - len(head)) // 3)


def _largest_setup(robot: str) -> bytes:
    """A valid run setup of the largest size the schema allows: a path and a recording of
    3,000 poses each, at full precision, and 10,000 trials."""
    n = 3000
    t = np.arange(n) * 0.1
    rows = np.stack([0.01 * t + 1e-12, 0.005 * np.sin(t), 0 * t, 0 * t, 0 * t, 0.01 * t], 1)
    rows = rows + np.pi * 1e-9  # 17 significant digits everywhere
    spec = RunSpec(
        path=rows.tolist(),
        human=HumanSource.RECORDED,
        human_recording=rows.tolist(),
        n_points=n,
    )
    message = {
        "robot": robot,
        "run_id": "x" * 128,
        "trials": list(range(10_000)),
        "spec": spec.model_dump(mode="json"),
    }
    return Contract().encode("run_setup", message)


def payload_of(kind: str, robot: str, run_id: str) -> bytes:
    contract = Contract()
    if kind == "estop-legal":
        message = {
            "robot": robot,
            "engaged": False,  # a release stamped long ago: parsed, checked, refused
            "stamp_us": now_us() - 600_000_000,
            "reason": "\U0001f6d1" * 500,
            "authority": "a" * 64,
        }
        return json.dumps(message).encode()  # ASCII: every emoji as two \u escapes
    if kind == "command-legal":
        head = {"robot": robot, "run_id": run_id, "step": 0, "stamp_us": now_us(), "lanes": 1}
        u = np.full((1, 9), np.pi)
        return contract.encode_frame("command", head, [("u", u)])
    if kind == "setup-legal":
        return _largest_setup(robot)
    if kind == "estop-huge":
        return _huge_array()
    if kind == "command-huge":
        return b"CTF1" + (16).to_bytes(4, "little") + b"{}" + b"\0" * (HUGE_BYTES - 10)
    if kind == "setup-huge":
        return _huge_array()
    raise SystemExit(f"unknown kind {kind!r}; one of {', '.join(KINDS)}")


def _say(line: dict[str, object]) -> None:
    sys.stdout.write(json.dumps(line) + "\n")
    sys.stdout.flush()


def main(endpoint: str, robot: str, run_id: str, kind: str) -> int:
    payload = payload_of(kind, robot, run_id)
    stop = threading.Event()
    sent = [0]
    with zenoh.open(zenoh_config.config("client", [endpoint])) as session:
        _say({"ready": True, "bytes": len(payload)})
        if sys.stdin.readline().strip() != "go":
            return 1

        def flood_puts(key: str) -> None:
            publisher = zenoh_config.control_publisher(session, key)
            while not stop.is_set():
                publisher.put(payload)
                sent[0] += 1
                if sent[0] == 1:
                    _say({"flooding": True})
            publisher.undeclare()

        def flood_setups() -> None:
            key = keys.robot_setup(robot)
            while not stop.is_set():
                for _ in session.get(key, payload=payload, timeout=10.0):
                    pass
                sent[0] += 1

        if kind.startswith("setup"):
            threads = [threading.Thread(target=flood_setups) for _ in range(SETUPS_IN_FLIGHT)]
        else:
            key = keys.estop(robot) if kind.startswith("estop") else keys.command(robot)
            threads = [threading.Thread(target=flood_puts, args=(key,))]
        for thread in threads:
            thread.start()
        if kind.startswith("setup"):
            time.sleep(0.01)  # the gets are out: no reply is needed to flood
            _say({"flooding": True})
        sys.stdin.readline()  # "stop", or the end of stdin
        stop.set()
        for thread in threads:
            thread.join(30.0)
    _say({"sent": sent[0]})
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
