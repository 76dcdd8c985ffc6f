"""What a node with a given certificate may do through the router: the access-control probe.

``python -m tests.deploy.netns_probe --zenoh-config FILE --connect EP --seconds S`` opens a
client session (failing within a few seconds if the TLS handshake is refused), subscribes
to every cotransport key and puts its name on ``cotransport/probe/<name>`` every 0.2 s,
then prints one JSON line: whether the session opened, how many samples of others it saw
and which probes' puts reached it.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence

import zenoh

from cotransport.runtime import zenoh_config


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--name", required=True)
    args = parser.parse_args(argv)
    conf = zenoh_config.from_args(args)
    conf.insert_json5("connect/timeout_ms", "5000")  # give up, unlike a service
    conf.insert_json5("connect/exit_on_failure", "true")
    seen = 0
    probes: set[str] = set()
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal seen
        key = str(sample.key_expr)
        if key == f"cotransport/probe/{args.name}":
            return  # its own puts, delivered in the session
        with lock:
            seen += 1
            if key.startswith("cotransport/probe/"):
                probes.add(sample.payload.to_string())

    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(json.dumps({"opened": False, "error": str(exc)[:300]}), flush=True)
        return 0
    with session:
        session.declare_subscriber("cotransport/**", on_sample)
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            session.put(f"cotransport/probe/{args.name}", args.name)
            time.sleep(0.2)
    with lock:
        report = {"opened": True, "seen": seen, "probes": sorted(probes)}
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
