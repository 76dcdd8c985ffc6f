"""A Zenoh router in a Python process (``mode: router``), for the embedded stack and tests.

Production deployments use the ``eclipse/zenoh`` router (docker-compose.yml); this one
routes the same traffic without its REST and storage plugins.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-router", description=__doc__)
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-config", metavar="FILE")
    args = parser.parse_args(argv)
    listen = args.listen or [zenoh_config.DEFAULT_ROUTER]
    conf = zenoh_config.config("router", args.connect, listen, args.zenoh_config)
    return serve(conf, f"router on {', '.join(listen)}", lambda session: _Routing())


class _Routing:
    """A router session serves no keys of its own: there is nothing to undeclare."""

    def close(self) -> None:
        pass


if __name__ == "__main__":
    raise SystemExit(main())
