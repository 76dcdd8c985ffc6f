"""A Foxglove WebSocket client as the Foxglove app is one: the SDK's subprotocol, the
server's channel advertisements, subscriptions, binary message data, parameters."""

from __future__ import annotations

import json
import struct
import time
from collections import defaultdict
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

#: What the Foxglove SDK's server speaks (it refuses a handshake without it: HTTP 400).
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
MESSAGE_DATA = 0x01  # the server's binary opcode of a message


class FoxgloveClient:
    """One connection; :meth:`pump` reads what came and subscribes to every new channel."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.ws: ClientConnection = connect(
            f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10, legacy=True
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
