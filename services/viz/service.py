"""Viz service: a robot's run live in Foxglove, over the Foxglove SDK's WebSocket server.

``cotransport-viz --robot fetch0`` serves ``ws://127.0.0.1:8765`` (Foxglove: Open connection,
Foxglove WebSocket) in the SDK's subprotocol ``foxglove.sdk.v1``, and ``ws://127.0.0.1:8766``
in the older ``foxglove.websocket.v1`` (Lichtblick, Foxglove Studio), each client of which is
relayed to the first (:mod:`cotransport.services.viz.relay`). It subscribes to the robot's
``state``, ``human``, ``horizon`` and ``events`` keys, validates every message against the
contract as every receiver does (a bad one is rejected, counted and logged), and shows each
on a channel of its key (the JSON form, the project's schema) and the views of
:mod:`cotransport.runtime.scene`. It cannot check who sent a message (a run's keys go to its
planner alone): it shows what the bus carries for the robot, a forged state or event
included, so it is a view, never the word on whether the robot is stopped. The model file is
the parameter ``/robot_description`` and, every second, a message on the topic of that name:
the 3D panel draws the Fetch at the link transforms of every state.

Passive: it declares subscribers and nothing else (no publisher, queryable or query), so it
never speaks on a robot's command, e-stop or setup keys. The Zenoh callbacks only queue; a
thread draws. Samples that find the queue full are dropped and counted, so a slow view never
holds the router's queues to it (control keys are published with congestion control BLOCK).
Each Foxglove client has its own bounded backlog in the SDK: a client that does not read
loses its oldest messages, and is disconnected once its queue of control messages fills too.

The Foxglove WebSocket protocol has no authentication: anyone who reaches either port sees
the run. Both bind to 127.0.0.1 unless told otherwise (``--host``).
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any, NoReturn

import zenoh

from cotransport.extras import requires_extra
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.runtime.scene import (
    FOXGLOVE_SCHEMAS,
    ROBOT_DESCRIPTION_TOPIC,
    VIEWS,
    foxglove_views,
    robot_description,
)
from cotransport.wire import keys
from cotransport.wire.frames import PER_LANE, json_form_schema
from cotransport.wire.kinds import kind_of_key
from cotransport.wire.messages import BadMessage, Contract

from .relay import V1Relay

with requires_extra("viz", "live view"):
    import foxglove
    from foxglove.websocket import Capability, Client, Parameter, ServerListener

log = logging.getLogger("cotransport.viz")

#: The keys of a robot drawn (``cotransport/<robot>/<name>``): never its command, e-stop or
#: setup keys, which the view has no business on.
SHOWN_KEYS = ("state", "human", "horizon", "events")
DEFAULT_PORT = 8765
#: The port of the older subprotocol, ``foxglove.websocket.v1``.
DEFAULT_V1_PORT = 8766
#: Samples waiting to be drawn, at most; a view behind by more drops new ones (counted).
QUEUE_LIMIT = 256
#: Messages the SDK buffers per client before it drops the client's oldest.
CLIENT_BACKLOG = 256
#: How often the view's counts (``cotransport/<robot>/viz``) and the model file go out (s).
STATUS_INTERVAL_S = 1.0
STATUS_SCHEMA = {
    "title": "cotransport.VizStatus",
    "description": "What the live view received, showed, rejected and dropped so far",
    "type": "object",
    "properties": {
        name: {"type": "integer", "minimum": 0}
        for name in ("received", "shown", "rejected", "dropped")
    },
    "required": ["received", "shown", "rejected", "dropped"],
}


def local_address(host: str) -> str:
    """Where this host reaches a server bound to ``host``: loopback for every address."""
    return {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(host, host)


class SdkLogLimit(logging.Filter):
    """Lets at most ``per_second`` of the SDK's records a second through (others pass): the
    SDK logs every bad frame a client sends, and such a client would fill the log."""

    def __init__(self, per_second: int = 10) -> None:
        super().__init__()
        self.per_second = per_second
        self.left_out = 0
        self._second, self._count = 0, 0

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.name.startswith("foxglove"):
            return True
        second = int(record.created)
        if second != self._second:
            self._second, self._count = second, 0
        self._count += 1
        if self._count <= self.per_second:
            return True
        self.left_out += 1
        return False


class RobotDescription(ServerListener):
    """Answers Foxglove's parameter requests with ``/robot_description``, read-only."""

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        wanted = not param_names or ROBOT_DESCRIPTION_TOPIC in param_names
        return [Parameter(ROBOT_DESCRIPTION_TOPIC, value=robot_description())] if wanted else []

    def on_set_parameters(
        self, client: Client, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        return self.on_get_parameters(client, [p.name for p in parameters], request_id)


class LiveView:
    """The service: subscribers on a robot's keys, a drawing thread, a WebSocket server.

    Args:
        session: An open Zenoh session.
        robot: The robot namespace shown.
        host: The address the WebSocket server binds to.
        port: Its port (0: any free one, :attr:`port` says which).
        contract: Validates what arrives.
        v1_port: The port of ``foxglove.websocket.v1`` (0: any free one, :attr:`v1_port`
            says which; None: none).
    """

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        contract: Contract | None = None,
        v1_port: int | None = DEFAULT_V1_PORT,
    ) -> None:
        self.robot = robot
        self.contract = contract or Contract()
        self.counts: Counter[str] = Counter()  # received, shown, dropped
        self._counts_lock = threading.Lock()
        self._queue: queue.Queue[tuple[str, bytes] | None] = queue.Queue(QUEUE_LIMIT)
        self.sdk_log = SdkLogLimit()
        for handler in logging.getLogger().handlers:  # a child logger's records skip the
            handler.addFilter(self.sdk_log)  # filters of its parents, never its handlers'
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self.server = foxglove.start_server(
            name=f"cotransport {robot}",
            host=host,
            port=port,
            capabilities=[Capability.Parameters],
            server_listener=RobotDescription(),
            context=self._context,
            message_backlog_size=CLIENT_BACKLOG,
        )
        self.port = self.server.port
        self.relay: V1Relay | None = None
        if v1_port is not None:
            try:
                self.relay = V1Relay(local_address(host), self.port, host, v1_port)
            except BaseException:
                self.server.stop()
                raise
        self.v1_port = self.relay.port if self.relay is not None else None
        self._advertise()
        self._thread = threading.Thread(target=self._draw, name="viz-draw", daemon=True)
        self._thread.start()
        self._subscribers = [
            session.declare_subscriber(f"{keys.PREFIX}/{robot}/{name}", self._on_sample)
            for name in SHOWN_KEYS
        ]
        log.info("showing %s/%s/* on ws://%s:%d", keys.PREFIX, robot, host, self.port)
        if self.v1_port is not None:
            log.info("and in foxglove.websocket.v1 on ws://%s:%d", host, self.v1_port)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
            dropped = 0
        except queue.Full:
            dropped = 1
        with self._counts_lock:  # Zenoh calls back from several threads
            self.counts["received"] += 1
            self.counts["dropped"] += dropped

    def _draw(self) -> None:
        next_status = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=STATUS_INTERVAL_S)
            except queue.Empty:
                item = ("", b"")
            if item is None:
                return
            if item[0]:
                try:
                    self.show(*item)
                except Exception:  # a bug in a view must not end the drawing
                    self.counts["failed"] += 1
                    log.exception("showing a message of %s failed", item[0])
            if time.monotonic() >= next_status:
                next_status = time.monotonic() + STATUS_INTERVAL_S
                self._status()

    def show(self, key: str, payload: bytes) -> bool:
        """Validate one message of ``key`` and show it and its views; False if rejected."""
        kind = kind_of_key(key)
        if kind is None:
            return False
        try:
            if kind in PER_LANE:
                message = self.contract.decode_frame(kind, payload).json_form()
            else:
                message = self.contract.decode(kind, payload)
            if message["robot"] != self.robot:  # rule 1: the robot of its key
                self.contract.rejected[kind] += 1
                raise BadMessage(kind, "robot", f"{message['robot']!r} on {key}")
            if len(message.get("costs", ())) != len(message.get("candidates", ())):  # rule 12
                self.contract.rejected[kind] += 1
                raise BadMessage(kind, "costs", "not one per candidate")
        except BadMessage as exc:
            self.contract.report(log, exc)
            return False
        self._log(key, kind, message)
        # the views cost more than the rest: drawn only when some client subscribes to one
        if any(
            self._channel(f"{key}/{suffix}", schema).has_sinks() for suffix, schema in VIEWS[kind]
        ):
            for suffix, schema, data in foxglove_views(kind, message):
                self._log(f"{key}/{suffix}", schema, data)
        self.counts["shown"] += 1
        return True

    def _advertise(self) -> None:
        """Every channel at once: a client subscribes to what it is told of, so a channel
        made by its first message would lose that message (a run's start) to every client."""
        self._channel(ROBOT_DESCRIPTION_TOPIC, "std_msgs/String")
        self._channel(f"{keys.PREFIX}/{self.robot}/viz", "cotransport.VizStatus")
        for name in SHOWN_KEYS:
            key = f"{keys.PREFIX}/{self.robot}/{name}"
            kind = kind_of_key(key)
            assert kind is not None
            self._channel(key, kind)
            for suffix, schema in VIEWS[kind]:
                self._channel(f"{key}/{suffix}", schema)

    def _channel(self, topic: str, schema_name: str) -> foxglove.Channel:
        if topic not in self._channels:
            if schema_name in FOXGLOVE_SCHEMAS:
                document = FOXGLOVE_SCHEMAS[schema_name]
            elif schema_name in PER_LANE:
                document = json_form_schema(schema_name, self.contract.schemas[schema_name])
            elif schema_name == STATUS_SCHEMA["title"]:
                document = STATUS_SCHEMA
            else:
                document = self.contract.schemas[schema_name]
            schema = foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(document).encode()
            )
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._context
            )
        return self._channels[topic]

    def _log(self, topic: str, schema_name: str, data: dict[str, Any]) -> None:
        channel = self._channel(topic, schema_name)
        if channel.has_sinks():  # no client subscribes: nothing to encode
            channel.log(data)

    def _status(self) -> None:
        status = {name: self.counts[name] for name in ("received", "shown", "dropped")}
        status["rejected"] = sum(self.contract.rejected.values())
        self._log(f"{keys.PREFIX}/{self.robot}/viz", "cotransport.VizStatus", status)
        description = {"data": robot_description()}
        self._log(ROBOT_DESCRIPTION_TOPIC, "std_msgs/String", description)

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._queue.put(None)
        self._thread.join(5.0)
        if self.relay is not None:
            self.relay.close()
        self.server.stop()
        log.info(
            "received %d samples, showed %d, dropped %d while behind; %s; %d lines of the "
            "Foxglove server left out of the log",
            self.counts["received"],
            self.counts["shown"],
            self.counts["dropped"],
            self.contract.summary(),
            self.sdk_log.left_out,
        )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport-viz", description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--robot", default="fetch0", help="shows cotransport/<robot>/*")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default loopback; the protocol has no authentication: "
        "0.0.0.0 shows the run to anyone who reaches the port)",
    )
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help="WebSocket port (foxglove.sdk.v1)"
    )
    parser.add_argument(
        "--v1-port",
        type=int,
        default=DEFAULT_V1_PORT,
        help="WebSocket port of the older subprotocol foxglove.websocket.v1 (Lichtblick, "
        "Foxglove Studio); -1: none",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> NoReturn:
    args = build_parser().parse_args(argv)
    serve(
        zenoh_config.from_args(args),
        "viz",
        lambda session: LiveView(
            session,
            args.robot,
            args.host,
            args.port,
            v1_port=args.v1_port if args.v1_port >= 0 else None,
        ),
    )
