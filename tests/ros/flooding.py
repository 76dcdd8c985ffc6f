"""The watchdog's stop time under a flood: one command, then silence, while ``flood.py``
floods a key of the bridge; what reached the robot is read from ``fetch_probe.py listen``.

Shared by ``test_bridge_flood.py`` and ``scripts/bench_bridge_flood.py``.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

from .bridge_helpers import ROBOT, Wire
from .conftest import RosGraph

FLOOD = Path(__file__).resolve().parent / "flood.py"
#: The command whose stop is timed: the base moves at 0.3 m/s until the bridge stops it.
MOVE = [0.3, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
#: How long the flood goes on after the command's state came back (s): well past the
#: watchdog, and past a stop a frozen watchdog would make late.
FLOOD_AFTER_S = 1.5
#: How long the command's state may take under a flood (s).
STATE_WITHIN_S = 30.0


class Flooder:
    """``flood.py`` in a process of its own, ready to flood (its payload built)."""

    def __init__(self, endpoint: str, run_id: str, kind: str) -> None:
        self.kind = kind
        self.proc = subprocess.Popen(
            [sys.executable, str(FLOOD), endpoint, ROBOT, run_id, kind],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.ready = self._line()

    def _line(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise AssertionError(f"flood.py {self.kind} exited with {self.proc.wait(10)}")
        answer: dict[str, Any] = json.loads(line)
        return answer

    def _send(self, word: str) -> None:
        stdin: IO[str] | None = self.proc.stdin
        assert stdin is not None
        stdin.write(word + "\n")
        stdin.flush()

    def go(self) -> None:
        """Start flooding; returns once the first message is out."""
        self._send("go")
        assert self._line() == {"flooding": True}

    def stop(self) -> int:
        """Stop flooding; how many messages went out."""
        self._send("stop")
        sent = int(self._line()["sent"])
        assert self.proc.wait(60) == 0
        return sent

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class Stop(NamedTuple):
    """When the watchdog's zero Twist reached the robot, after the command's Twist (s)."""

    stop_s: float | None  # None: no zero Twist came after the command's
    sent: int  # messages of the flood
    answered: bool  # the state after the command came (within STATE_WITHIN_S)


@contextlib.contextmanager
def flooding(endpoint: str, run_id: str, kind: str | None) -> Iterator[Flooder | None]:
    """A flooder of ``kind`` (None: none), killed on the way out."""
    if kind is None:
        yield None
        return
    flooder = Flooder(endpoint, run_id, kind)
    try:
        yield flooder
    finally:
        flooder.kill()


def timed_stop(
    graph: RosGraph, endpoint: str, wire: Wire, run_id: str, step: int, kind: str | None
) -> Stop:
    """Send the command of ``step`` (the run must be at that step), flood with ``kind`` (None:
    no flood) from before it until :data:`FLOOD_AFTER_S` after its state came, and time the
    watchdog's stop as the robot saw it."""
    enough = graph.log_dir / f"listened-{run_id}-{step}"
    with flooding(endpoint, run_id, kind) as flooder:
        probe = graph.start_probe("listen", "--duration-s", "60", "--until-file", str(enough))
        probe.wait_ready()
        if flooder is not None:
            flooder.go()
        wire.command(run_id, step, MOVE)
        answered = wire.wait_state(run_id, step + 1, timeout_s=STATE_WITHIN_S) is not None
        time.sleep(FLOOD_AFTER_S)  # the attack goes on: the stop is due meanwhile
        sent = flooder.stop() if flooder is not None else 0
        enough.touch()
        report = probe.report()
    twists = report["cmd_vel"]
    moved = next((t for t in twists if t[1] == MOVE[0]), None)
    assert moved is not None, f"the command never reached the robot: {twists}"
    zero = next((t for t in twists if t[0] > moved[0] and t[1:] == [0.0, 0.0]), None)
    return Stop(None if zero is None else zero[0] - moved[0], sent, answered)
