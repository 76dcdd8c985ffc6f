"""A Zenoh router in a Python process (``mode: router``), for the embedded stack and tests.

Production deployments use the ``eclipse/zenoh`` router (docker-compose.yml); this one
routes the same traffic without its REST and storage plugins.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

import zenoh

from cotransport import zenoh_config
from cotransport.servicekit import stop_on_signals

log = logging.getLogger("cotransport.router")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-router", description=__doc__)
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-config", metavar="FILE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    listen = args.listen or [zenoh_config.DEFAULT_ROUTER]
    conf = zenoh_config.config("router", args.connect, listen, args.zenoh_config)
    stop = stop_on_signals()
    with zenoh.open(conf):
        log.info("router listening on %s", ", ".join(listen))
        stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
