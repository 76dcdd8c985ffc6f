"""Zenoh router and client for the container smoke test of deploy/podman.

`router` opens a Zenoh session in router mode (standing in for zenohd, which cannot be
fetched on the build machines) and keeps the last value put under ``smoke/**``, answering
gets from it. `client` connects to the router, puts a fresh value and gets it back.
Both close their session on SIGTERM, so `compose down` does not wait for the kill timeout.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import uuid

import zenoh

KEY = "smoke/ping"


def _stop_on_sigterm() -> threading.Event:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return stop


def run_router(listen: str) -> int:
    """Route traffic and serve the last value put under ``smoke/**`` until SIGTERM."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    stop = _stop_on_sigterm()
    store: dict[str, bytes] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            store[str(sample.key_expr)] = sample.payload.to_bytes()

    def on_query(query: zenoh.Query) -> None:
        with query:  # finalizes the query, so the caller does not wait for its timeout
            with lock:
                hits = [(k, v) for k, v in store.items() if query.key_expr.intersects(k)]
            for key, value in hits:
                query.reply(key, value)

    with zenoh.open(conf) as session:
        session.declare_subscriber("smoke/**", on_sample)
        session.declare_queryable("smoke/**", on_query)
        print(f"router listening on {listen}", flush=True)
        stop.wait()
        print("router: SIGTERM, closing session", flush=True)
    return 0


def run_client(connect: str, deadline_s: float) -> int:
    """Put a nonce under KEY and get it back through the router; 0 on success."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("connect/timeout_ms", "-1")  # wait for a router that is not up yet
    conf.insert_json5("scouting/multicast/enabled", "false")
    nonce = uuid.uuid4().hex
    t0 = time.monotonic()
    with zenoh.open(conf) as session:
        t_open = time.monotonic() - t0
        while time.monotonic() - t0 < deadline_s:
            t_put = time.monotonic()
            session.put(KEY, nonce)
            for reply in session.get(KEY, timeout=2.0):
                if reply.ok is not None and reply.ok.payload.to_string() == nonce:
                    rtt_ms = (time.monotonic() - t_put) * 1e3
                    print(
                        f"ROUNDTRIP OK key={KEY} open={t_open:.2f}s "
                        f"put+get={rtt_ms:.1f}ms total={time.monotonic() - t0:.2f}s",
                        flush=True,
                    )
                    return 0
            time.sleep(0.2)
    print(f"ROUNDTRIP FAILED after {deadline_s}s", file=sys.stderr, flush=True)
    return 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="role", required=True)
    router = sub.add_parser("router")
    router.add_argument("--listen", default="tcp/0.0.0.0:7447")
    client = sub.add_parser("client")
    client.add_argument("--connect", default="tcp/router:7447")
    client.add_argument("--deadline-s", type=float, default=30.0)
    args = parser.parse_args()
    if args.role == "router":
        return run_router(args.listen)
    return run_client(args.connect, args.deadline_s)


if __name__ == "__main__":
    sys.exit(main())
