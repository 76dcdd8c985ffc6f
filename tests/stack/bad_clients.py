"""Bad Foxglove clients of a live view, in a process of their own (so that they share no
interpreter with the planner they must not slow): ``python -m stack.bad_clients PORT
[SUBPROTOCOL]`` (the SDK's ``foxglove.sdk.v1`` by default, or the older
``foxglove.websocket.v1`` on the view's port of it).

Three at once until SIGTERM: one sends frames no Foxglove client sends (bad JSON, unknown
ops, random binary, ids of no channel, a publish without the capability, raw bytes as a
handshake), reconnecting whenever it is dropped; one subscribes to every channel and
unsubscribes again as fast as it can; one subscribes to everything and never reads. Prints
``ready`` once all three are at work (:data:`AT_WORK`: whatever the machine's speed, a run
started then has them all through it), and on SIGTERM one JSON line of what each did.
"""

from __future__ import annotations

import json
import signal
import socket
import sys
import threading
import time
from collections import Counter

import numpy as np
from websockets.typing import Subprotocol

from stack.foxglove_client import SUBPROTOCOL, FoxgloveClient

#: Between two bursts of each client (s): at most 1,000 bad frames and 500 rounds of
#: subscriptions a second. Faster, on the 2-core test machine, they take the CPU that the
#: stack's own processes need: a measure of the host, not of the live view.
PAUSE_S = 0.002
JUNK = [
    "{",
    "null",
    '{"op": "nothing"}',
    '{"op": "subscribe"}',
    "[]" * 1000,
    '{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]}',
    '{"op": "advertise", "channels": [{"id": 1, "topic": "cotransport/fetch0/command", '
    '"encoding": "json", "schemaName": "x"}]}',
    '{"op": "setParameters", "parameters": [{"name": "/robot_description", "value": "x"}]}',
]
#: What each client has done before ``ready`` (at most 30 s).
AT_WORK = {"garbage_frames": 200, "storm_subscriptions": 200}


def garbage(port: int, subprotocol: Subprotocol, stop: threading.Event, done: Counter[str]) -> None:
    rng = np.random.default_rng(1)
    while not stop.is_set():
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=2) as raw:
                raw.sendall(rng.bytes(4096))
            client = FoxgloveClient(port, subprotocol=subprotocol)
            done["garbage_connections"] += 1
            while not stop.is_set():
                client.ws.send(JUNK[int(rng.integers(len(JUNK)))])
                client.ws.send(rng.bytes(int(rng.integers(1, 2048))))
                done["garbage_frames"] += 2
                time.sleep(PAUSE_S)
        except Exception:  # dropped by the server, as it may be: come back
            done["garbage_dropped"] += 1
            time.sleep(0.01)


def storm(port: int, subprotocol: Subprotocol, stop: threading.Event, done: Counter[str]) -> None:
    client = FoxgloveClient(port, subprotocol=subprotocol)
    client.pump(0.5)
    ids, n = list(client.channels), 1000
    while not stop.is_set() and not client.closed:
        subscriptions = [{"id": n + i, "channelId": c} for i, c in enumerate(ids)]
        client.send("subscribe", subscriptions=subscriptions)
        client.send("unsubscribe", subscriptionIds=[s["id"] for s in subscriptions])
        n += len(ids)
        done["storm_subscriptions"] += len(ids)
        client.pump(PAUSE_S)


def main(port: int, subprotocol: Subprotocol = SUBPROTOCOL) -> None:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    done: Counter[str] = Counter()
    slow = FoxgloveClient(port, subprotocol=subprotocol)  # its reader stops once its queue is full
    slow.pump(0.5)
    done["slow_subscribed"] = len(slow.channels)
    threads = [
        threading.Thread(target=work, args=(port, subprotocol, stop, done), daemon=True)
        for work in (garbage, storm)
    ]
    for thread in threads:
        thread.start()
    end = time.monotonic() + 30.0
    while any(done[k] < n for k, n in AT_WORK.items()) and time.monotonic() < end:
        time.sleep(0.01)
    print("ready", flush=True)
    while not stop.wait(0.1):
        pass
    for thread in threads:
        thread.join(10)
    print(json.dumps(dict(done)), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), *(Subprotocol(name) for name in sys.argv[2:3]))
