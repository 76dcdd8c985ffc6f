"""The simulators an experiment's batches run on, and the slots that feed them.

Every simulator holds a liveliness token (``cotransport/sims/<id>``) and owns the robot
namespaces ``<id>-…``. An experiment gives each live one ``slots`` batches at a time, on
``<id>-x0``, ``<id>-x1``, …: a slot takes the next batch when its last one ends, so a
simulator that runs batches faster (a larger host, a lighter backend) takes more of them,
its share of the experiment following its measured rate. A simulator that goes away loses
its batches in flight: they go back to the queue, for another one to run from the start
(the same seeds: the same numbers), and its slots close. One that joins mid-experiment gets
slots at once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import zenoh

from cotransport.errors import CotransportError
from cotransport.runtime.remote import RunCancelledError, RunError
from cotransport.wire import keys

log = logging.getLogger("cotransport.planner.sims")

T = TypeVar("T")


@dataclass
class SimStats:
    """What the API knows of one simulator: the batches it ran and how fast."""

    batches: int = 0  # finished
    lost: int = 0  # batches it was running when it went away (run again elsewhere)
    trial_steps: int = 0  # of its finished batches
    busy_s: float = 0.0  # time its slots spent on them
    in_flight: int = 0
    gone: threading.Event = field(default_factory=threading.Event)

    def rate(self) -> float:
        """Trial-steps per second a slot of it ran at (0 before its first batch)."""
        return self.trial_steps / self.busy_s if self.busy_s > 0 else 0.0


class SimFleet:
    """The live simulators, by their liveliness tokens.

    Args:
        session: An open Zenoh session.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.stats: dict[str, SimStats] = {}
        self._live: set[str] = set()
        self._changed = threading.Condition()
        self._tokens = session.liveliness().declare_subscriber(
            keys.SIMS, self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        sim_id = str(sample.key_expr).rsplit("/", 1)[-1]
        if keys.SIM_ID.fullmatch(sim_id) is None:
            return  # not a simulator's: it could own no namespace
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(sim_id)
                stats = self.stats.setdefault(sim_id, SimStats())
                if stats.gone.is_set():  # back: a new process
                    stats.gone = threading.Event()
            else:
                self._live.discard(sim_id)
                if sim_id in self.stats:
                    self.stats[sim_id].gone.set()
            self._changed.notify_all()
        joined = sample.kind == zenoh.SampleKind.PUT
        log.info("simulator %s %s", sim_id, "joined" if joined else "left")

    def live(self) -> list[str]:
        with self._changed:
            return sorted(self._live)

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Whether at least ``n`` simulators are live within ``timeout_s``."""
        with self._changed:
            return self._changed.wait_for(lambda: len(self._live) >= n, timeout_s)

    def close(self) -> None:
        self._tokens.undeclare()

    def spread(
        self,
        batches: Sequence[T],
        slots: int,
        run: Callable[[T, str, Stop], int],
        cancel: threading.Event,
        wait_s: float,
    ) -> None:
        """Run every batch on some live simulator, ``slots`` at a time on each.

        Args:
            batches: What to run, in order.
            slots: Batches in flight per simulator.
            run: ``run(batch, robot, stop)`` runs one batch on robot namespace ``robot``
                until it is done or ``stop.is_set()``; returns its trial-steps.
            cancel: Set to stop everything (the experiment's cancel).
            wait_s: How long batches wait for a simulator while none is live.

        Raises:
            RunCancelledError: ``cancel`` was set.
            RunError: No simulator came for ``wait_s``.
            CotransportError: The first failure of a batch whose simulator was still live;
                the other batches stop.
        """
        _Spreading(self, batches, slots, run, cancel).join(wait_s)


class Stop:
    """Set when any of its events is (the experiment's cancel, the simulator's loss)."""

    def __init__(self, *events: threading.Event) -> None:
        self.events = events

    def is_set(self) -> bool:
        return any(event.is_set() for event in self.events)


class _Spreading(Generic[T]):
    """One experiment's batches over the fleet: a queue, and a thread per slot."""

    def __init__(
        self,
        fleet: SimFleet,
        batches: Sequence[T],
        slots: int,
        run: Callable[[T, str, Stop], int],
        cancel: threading.Event,
    ) -> None:
        self.fleet, self.slots, self.run, self.cancel = fleet, slots, run, cancel
        self.halt = threading.Event()  # a batch failed: the others stop
        self.todo: deque[T] = deque(batches)
        self.running = 0
        self.failure: CotransportError | None = None
        self.threads: dict[str, list[threading.Thread]] = {}

    def join(self, wait_s: float) -> None:
        fleet, alone_since = self.fleet, time.monotonic()
        with fleet._changed:
            while self.running or (self.todo and not self.stopped()):
                for sim_id in fleet._live:  # every live one has its slots
                    if not any(t.is_alive() for t in self.threads.get(sim_id, [])):
                        self._start_slots(sim_id)
                if fleet._live or self.running:
                    alone_since = time.monotonic()
                elif time.monotonic() - alone_since > wait_s:
                    self.failure = self.failure or RunError(
                        f"no simulator (cotransport/sims/*) for {wait_s:.0f} s"
                    )
                    break
                fleet._changed.wait(0.5)
        for threads in self.threads.values():
            for thread in threads:
                thread.join()
        if self.failure is not None:
            raise self.failure
        if self.todo:
            raise RunCancelledError()

    def stopped(self) -> bool:
        return self.cancel.is_set() or self.halt.is_set()

    def _start_slots(self, sim_id: str) -> None:
        """(holds the fleet's lock) ``slots`` threads for ``sim_id``."""
        stats = self.fleet.stats[sim_id]
        self.threads[sim_id] = [
            threading.Thread(
                target=self._slot, args=(sim_id, stats, keys.sim_robot(sim_id, k)), daemon=True
            )
            for k in range(self.slots)
        ]
        for thread in self.threads[sim_id]:
            thread.start()

    def _next(self, stats: SimStats) -> T | None:
        with self.fleet._changed:
            if not self.todo or self.stopped() or stats.gone.is_set():
                return None
            self.running += 1
            stats.in_flight += 1
            return self.todo.popleft()

    def _slot(self, sim_id: str, stats: SimStats, robot: str) -> None:
        stop = Stop(self.cancel, self.halt, stats.gone)
        while (batch := self._next(stats)) is not None:
            started = time.monotonic()
            steps, failure = 0, None
            try:
                steps = self.run(batch, robot, stop)
            except CotransportError as exc:
                failure = exc
            with self.fleet._changed:
                self.running -= 1
                stats.in_flight -= 1
                if failure is None:
                    stats.batches += 1
                    stats.trial_steps += steps
                    stats.busy_s += time.monotonic() - started
                elif self.stopped():  # by the cancel, or after another's failure
                    self.todo.appendleft(batch)
                elif stats.gone.is_set():
                    stats.lost += 1
                    self.todo.appendleft(batch)  # from the start, on whoever is live
                    log.warning(
                        "simulator %s left during a batch (%s): it runs again", sim_id, failure
                    )
                else:
                    self.failure = failure
                    self.halt.set()  # the other batches stop at their next step
                self.fleet._changed.notify_all()
