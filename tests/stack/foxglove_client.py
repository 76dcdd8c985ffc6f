"""Foxglove WebSocket clients: one as the Foxglove app is one (the SDK's subprotocol, the
server's channel advertisements, subscriptions, binary message data, parameters), and
Foxglove's own reference client of the older subprotocol, ``@foxglove/ws-protocol`` under
node, as Lichtblick and Foxglove Studio speak it."""

from __future__ import annotations

import json
import struct
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

#: What the Foxglove SDK's server speaks (it refuses a handshake without it: HTTP 400).
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
#: What Lichtblick and Foxglove Studio speak: the same protocol under its older name.
V1_SUBPROTOCOL = Subprotocol("foxglove.websocket.v1")
MESSAGE_DATA = 0x01  # the server's binary opcode of a message
NODE_CLIENT = Path(__file__).parents[1] / "node" / "foxglove_v1_client.mjs"


class FoxgloveClient:
    """One connection; :meth:`pump` reads what came and subscribes to every new channel."""

    def __init__(
        self, port: int, host: str = "127.0.0.1", subprotocol: Subprotocol = SUBPROTOCOL
    ) -> None:
        self.ws: ClientConnection = connect(
            f"ws://{host}:{port}", subprotocols=[subprotocol], open_timeout=10, legacy=True
        )
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> its advertisement
        self.messages: defaultdict[str, list[Any]] = defaultdict(list)  # topic -> decoded
        self.parameters: dict[str, Any] = {}
        self._subscription_of: dict[int, int] = {}  # subscription id -> channel id
        self.closed = False

    def close(self) -> None:
        self.ws.close()

    def send(self, op: str, **fields: Any) -> None:
        self.ws.send(json.dumps({"op": op, **fields}))

    def pump(self, seconds: float) -> None:
        """Read for ``seconds`` (or until the server closes), subscribing to each channel as
        it is advertised."""
        end = time.monotonic() + seconds
        while not self.closed and (left := end - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=min(left, 0.2))
            except TimeoutError:
                continue
            except ConnectionClosed:
                self.closed = True
                return
            if isinstance(frame, bytes):
                self._message(frame)
            else:
                self._control(json.loads(frame))

    def pump_until(self, done: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if done():
                return True
            self.pump(0.2)
        return bool(done())

    def _control(self, message: dict[str, Any]) -> None:
        op = message["op"]
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            new = []
            for channel in message["channels"]:
                self.channels[channel["id"]] = channel
                subscription = len(self._subscription_of) + 1
                self._subscription_of[subscription] = channel["id"]
                new.append({"id": subscription, "channelId": channel["id"]})
            self.send("subscribe", subscriptions=new)
        elif op == "parameterValues":
            self.parameters.update({p["name"]: p.get("value") for p in message["parameters"]})

    def _message(self, frame: bytes) -> None:
        if frame[0] != MESSAGE_DATA:
            return
        subscription, _log_time_ns = struct.unpack_from("<IQ", frame, 1)
        channel = self.channels[self._subscription_of[subscription]]
        self.messages[channel["topic"]].append(json.loads(frame[13:]))

    def topics(self) -> dict[str, dict[str, Any]]:
        """Advertised channels by topic."""
        return {c["topic"]: c for c in self.channels.values()}


class ReferenceV1Client:
    """``@foxglove/ws-protocol``'s ``FoxgloveClient`` (tests/node/foxglove_v1_client.mjs) in
    a node process, read as :class:`FoxgloveClient` is: the same attributes, filled from the
    JSON lines it prints by a thread of this one."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.process = subprocess.Popen(
            ["node", str(NODE_CLIENT), f"ws://{host}:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.subprotocol: str | None = None
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.messages: defaultdict[str, list[Any]] = defaultdict(list)
        self.parameters: dict[str, Any] = {}
        self.errors: list[str] = []
        self.closed = False
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            event = json.loads(line)
            with self._changed:
                kind = event["event"]
                if kind == "open":
                    self.subprotocol = event["protocol"]
                elif kind == "serverInfo":
                    self.server_info = event["info"]
                elif kind == "advertise":
                    self.channels.update({c["id"]: c for c in event["channels"]})
                elif kind == "message":
                    self.messages[event["topic"]].append(event["data"])
                elif kind == "parameterValues":
                    self.parameters.update({p["name"]: p.get("value") for p in event["parameters"]})
                elif kind == "error":
                    self.errors.append(event["message"])
                self._changed.notify_all()
        code = self.process.wait()
        assert self.process.stderr is not None
        stderr = self.process.stderr.read()
        with self._changed:
            if code != 0:
                self.errors.append(f"node exited with {code}: {stderr}")
            self.closed = True
            self._changed.notify_all()

    def pump_until(self, done: Any, timeout_s: float) -> bool:
        """Wait until ``done()`` holds (checked whenever an event arrives), or the client
        has ended, or ``timeout_s``."""
        with self._changed:
            self._changed.wait_for(lambda: self.closed or done(), timeout_s)
            return bool(done())

    def pump(self, seconds: float) -> None:
        """Let ``seconds`` of events arrive."""
        with self._changed:
            self._changed.wait_for(lambda: self.closed, seconds)

    def topics(self) -> dict[str, dict[str, Any]]:
        """Advertised channels by topic."""
        with self._changed:
            return {c["topic"]: c for c in self.channels.values()}

    def close(self) -> None:
        """Stop the client (its errors stay in :attr:`errors`)."""
        if self.process.poll() is None:
            self.process.terminate()
        self._reader.join(30)


def main(port: int) -> None:
    """``python -m stack.foxglove_client PORT``: a client that reads everything, in a process
    of its own, until SIGTERM; prints ``ready``, then the messages it read per topic."""
    import signal
    import sys

    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    client = FoxgloveClient(port)
    client.pump(0.5)
    print("ready", flush=True)
    while not stop[0] and not client.closed:
        client.pump(0.2)
    json.dump({t: len(m) for t, m in client.messages.items()}, sys.stdout)
    print(flush=True)


if __name__ == "__main__":
    import sys

    main(int(sys.argv[1]))
