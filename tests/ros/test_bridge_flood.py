"""A flood on any key the bridge hears never holds up its watchdog: the bridge process against
rosmaster and the fake Fetch, a hostile Zenoh session (``flood.py``) putting the largest
legal or a 19.8 MB payload on the e-stop, command or setup key as fast as it can.

The bound asserted is loose (the stop must come within 1 s of the command, the watchdog
being 0.25 s) so that a slow machine passes; what it catches is a watchdog frozen behind a
message being parsed (2.5 s for a 19.8 MB e-stop). ``scripts/bench_bridge_flood.py``
prints the stop times themselves.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from .bridge_helpers import Wire
from .conftest import BridgeStarter
from .flood import KINDS
from .flooding import timed_stop

WATCHDOG_S = 0.25
#: The stop may come this late after the command's Twist under a flood (s).
STOP_WITHIN_S = 1.0
#: What the bridge logs of each flood (rate-limited), to show it was heard.
SEEN = {
    "estop-legal": "e-stop release by",
    "estop-huge": "bad estop message",
    "command-legal": "not signed by the run's planner",
    "command-huge": "bad command message",
    "setup-legal": "refused: robot fetch0 is in run",
    "setup-huge": "refused: robot fetch0 is in run",  # busy: answered before it is read
}


@pytest.fixture
def wire_of() -> Iterator[Any]:
    wires: list[Wire] = []

    def connect(endpoint: str) -> Wire:
        wires.append(Wire(endpoint))
        return wires[-1]

    yield connect
    for wire in wires:
        wire.close()


@pytest.mark.parametrize("kind", KINDS)
def test_a_flood_does_not_delay_the_watchdog(
    start_bridge: BridgeStarter, wire_of: Any, kind: str
) -> None:
    bridge = start_bridge("--watchdog-s", str(WATCHDOG_S))
    wire = wire_of(bridge.endpoint)
    run_id, reply = wire.setup()
    assert reply["ok"], reply
    assert wire.wait_state(run_id, 0) is not None

    stop = timed_stop(bridge.graph, bridge.endpoint, wire, run_id, 0, kind)

    assert stop.sent > 0
    assert stop.answered, "the command's state never came"
    assert stop.stop_s is not None, "the robot was never stopped"
    print(f"{kind}: {stop.sent} messages; zero Twist {stop.stop_s:.3f} s after the command's")
    assert stop.stop_s >= WATCHDOG_S - 0.05  # the watchdog's, not anything earlier
    assert stop.stop_s <= STOP_WITHIN_S
    log = bridge.log()
    assert "watchdog: no valid command" in log
    assert SEEN[kind] in log, f"the bridge never saw the flood ({SEEN[kind]!r} not in its log)"
