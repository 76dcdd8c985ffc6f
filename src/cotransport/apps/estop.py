"""``cotransport estop``: engage or release a robot's e-stop from an operator's console."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cotransport.errors import ParameterError
from cotransport.runtime import zenoh_config
from cotransport.wire import auth, keys, operators
from cotransport.wire.messages import Contract


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "estop",
        help="engage or release a robot's e-stop",
        description="Publish one e-stop message. With --as, it is signed with that "
        "operator's key: a robot side given operator keys releases an e-stop only on a "
        "release from the operator who engaged it.",
    )
    parser.add_argument("action", choices=("engage", "release"))
    parser.add_argument("--robot", required=True, help="robot name in the keys")
    parser.add_argument("--reason", default="operator", help="said in the robot's log")
    parser.add_argument("--as", dest="authority", help="sign as this operator")
    parser.add_argument(
        "--estop-keys",
        type=Path,
        help=f"the operator key file that holds --as (default ${operators.ENV_KEYS})",
    )
    zenoh_config.add_arguments(parser)
    parser.set_defaults(func=cmd_estop)


def cmd_estop(args: argparse.Namespace) -> int:
    """Publish the message. An engagement goes out whatever is wrong with the signing (it
    is then anyone's: stopping is never refused); a release that cannot be signed does not."""
    import zenoh

    engage = args.action == "engage"
    authority, key = args.authority, None
    if authority:
        try:
            key = operators.keys_from(args.estop_keys).get(authority)
            if key is None:
                raise ParameterError("as", "an operator of the key file", authority)
        except ParameterError as exc:
            if not engage:
                raise
            print(f"cotransport estop: {exc}; engaging unsigned", file=sys.stderr)
            authority = None
    message = operators.estop_message(args.robot, engage, args.reason[:500], authority)
    payload = Contract().encode("estop", message)
    tags = auth.sign(key, payload) if key and authority else None
    with zenoh.open(zenoh_config.from_args(args)) as session:
        zenoh_config.declare_publisher(session, keys.estop(args.robot)).put(
            payload, attachment=tags
        )
    print(json.dumps(message), file=sys.stderr)
    return 0
