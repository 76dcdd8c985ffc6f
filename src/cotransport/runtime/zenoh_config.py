"""One Zenoh configuration helper for every service: ``--mode``, ``--connect``, ``--listen``."""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Sequence

import zenoh

from cotransport.errors import ParameterError
from cotransport.wire.kinds import Qos, qos_of_key

MODES = ("peer", "client", "router")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every service takes to reach the Zenoh network."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", default="client", choices=MODES, help="default client")
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default {DEFAULT_ROUTER} in client mode)",
    )
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    group.add_argument(
        "--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file to start from"
    )


def config(
    mode: str = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | None = None,
) -> zenoh.Config:
    """A Zenoh config: multicast scouting off (hermetic), clients wait for their router.

    A client with ``connect/timeout_ms = -1`` keeps trying until the router is up, and
    reconnects when it comes back, so start order does not matter.
    """
    if mode not in MODES:
        raise ParameterError("mode", "one of " + ", ".join(MODES), mode)
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    endpoints = list(connect) or ([DEFAULT_ROUTER] if mode == "client" else [])
    if endpoints:
        conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    if mode == "client":
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def from_args(args: argparse.Namespace) -> zenoh.Config:
    return config(args.mode, args.connect, args.listen, args.zenoh_config)


def companion_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The config of a second session of the process that :func:`from_args` configures: it
    listens nowhere (the first does), and connects where the first connects, or, when that
    is nowhere (a peer that only listens), to the first's own listen endpoints."""
    connect = list(args.connect)
    if not connect and args.mode != "client":
        connect = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]") for e in args.listen]
    conf = config(args.mode, connect, (), args.zenoh_config)
    conf.insert_json5("listen/endpoints", "[]")
    return conf


#: The publisher options of each QoS class (schemas/keys.md, "QoS classes").
PUBLISHER_OPTIONS: dict[Qos, dict[str, object]] = {
    # never dropped (lockstep runs depend on every message), top priority, not batched
    Qos.CONTROL: {
        "congestion_control": zenoh.CongestionControl.BLOCK,
        "priority": zenoh.Priority.REAL_TIME,
        "express": True,
    },
    # observers must never slow the control loop
    Qos.EVENTS: {
        "congestion_control": zenoh.CongestionControl.DROP,
        "priority": zenoh.Priority.DATA_LOW,
    },
}


def declare_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of a robot key with its kind's QoS class (``kinds.CHANNELS``).

    Raises:
        ValueError: No kind is put on ``key``.
    """
    qos = qos_of_key(key)
    if qos is None:
        raise ValueError(f"no message kind is put on {key!r}")
    return session.declare_publisher(key, **PUBLISHER_OPTIONS[qos])  # type: ignore[arg-type]


def control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher of the control class on any key (a test's intruder on a made-up one)."""
    return session.declare_publisher(key, **PUBLISHER_OPTIONS[Qos.CONTROL])  # type: ignore[arg-type]


class Publishers:
    """``publish(key, payload, attachment)`` on publishers declared once per key, each
    with its kind's QoS."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def __call__(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self._publishers[key] = declare_publisher(self.session, key)
        publisher.put(payload, attachment=attachment)

    def close(self) -> None:
        with self._lock:
            for publisher in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
