"""The life of a service process: stopping on signals, serving until told to stop."""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING, NoReturn, Protocol, TypeVar

if TYPE_CHECKING:  # imported by serve(): a service's start imports nothing heavy before it
    import zenoh

log = logging.getLogger("cotransport.services")
T = TypeVar("T")

#: How often a waiting main thread wakes. A signal may be delivered to any thread, one of
#: Zenoh's too; Python then runs its handler only when the main thread next runs Python
#: code, and a main thread blocked on a lock with no timeout never does (a SIGTERM was
#: lost so in 1 of 4 runs of tests/stack/test_shutdown.py). Never wait without a timeout.
SIGNAL_POLL_S = 0.1


def run_main(module: str) -> NoReturn:
    """``python -m cotransport.services.<name>``: SIGTERM and SIGINT end the process with
    status 0 even while it still imports (as PID 1 of a container it would ignore them, and
    be killed after the grace period), then the service module's ``main()`` runs."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _exit_while_starting)
    sys.exit(importlib.import_module(module).main())


def _exit_while_starting(signum: int, frame: FrameType | None) -> None:
    # not SystemExit: an interpreter shutdown with Zenoh imported half-way can hang
    exit_now(0)


def stop_on_signals() -> threading.Event:
    """An event set by SIGTERM or SIGINT: services close their Zenoh session and exit
    (Python as PID 1 would otherwise ignore SIGTERM in a container)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


class Service(Protocol):
    def close(self) -> None: ...


def serve(
    conf: zenoh.Config,
    name: str,
    build: Callable[[zenoh.Session], Service],
    close_timeout_s: float = 3.0,
    failing: Callable[[], int] | None = None,
    stopped_while_building: Callable[[], object] | None = None,
) -> NoReturn:
    """The life of a service process: open the session, build the service on it, serve
    until SIGTERM or SIGINT, undeclare, close the session, exit with status 0.

    ``failing()``, asked every :data:`SIGNAL_POLL_S` while it serves, is the exit status of
    a service that can no longer serve (what it drives has gone), 0 while it can: the
    service is closed as on a signal and the process exits with that status.
    ``stopped_while_building()`` runs when a signal comes before ``build`` has returned
    (what it started must stop: a robot's motion), and the process exits with status 0.

    Zenoh can block where a signal cannot interrupt it: ``zenoh.open`` waiting for a router
    that is not up, a declaration or a close whose router is gone. Opening, building and
    closing run in helper threads, so the process still exits promptly with status 0 on
    SIGTERM (a container runtime would otherwise SIGKILL it after its grace period); an
    error while opening, building or closing the service ends it with status 1.
    """
    import zenoh

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stop = stop_on_signals()
    session = interruptibly(stop, name, "reaching the Zenoh network", lambda: zenoh.open(conf))
    service = interruptibly(
        stop, name, "starting", lambda: build(session), on_stop=stopped_while_building
    )
    log.info("%s ready", name)
    status = 0
    while not stop.wait(SIGNAL_POLL_S) and not status:
        status = failing() if failing is not None else 0
    closed = close_within(close_timeout_s, name, service.close, then=session.close)
    log.info("%s stopped", name)
    # No interpreter shutdown: Zenoh's callback threads may still wake up holding objects
    # it is tearing down (seen as SIGSEGV or SIGABRT at exit). Everything is closed.
    exit_now(status or (0 if closed else 1))


def close_within(
    timeout_s: float, name: str, close: Callable[[], object], then: Callable[[], object]
) -> bool:
    """``close()`` (the service: it finishes what it writes) and ``then()`` (its Zenoh
    session, which may never return when the router is gone) in a helper thread, waiting
    at most ``timeout_s`` for both. True when ``close()`` returned without an error."""
    closed = threading.Event()

    def closing() -> None:
        try:
            close()
            closed.set()
        except Exception:
            log.exception("%s: error while closing", name)
        then()

    thread = _in_thread(closing)
    thread.join(timeout_s)
    if thread.is_alive():
        log.warning("%s: not closed within %.0f s; exiting", name, timeout_s)
    return closed.is_set()


def interruptibly(
    stop: threading.Event,
    name: str,
    what: str,
    work: Callable[[], T],
    on_stop: Callable[[], object] | None = None,
) -> T:
    """``work()`` in a helper thread while the main thread waits where signals reach it:
    a stop runs ``on_stop()`` and exits (status 0), a failure (its traceback printed) with
    status 1."""
    done: list[T] = []
    thread = _in_thread(lambda: done.append(work()))
    while thread.is_alive():
        if stop.wait(0.1):
            log.info("%s: stopped before %s", name, what)
            if on_stop is not None:
                on_stop()
            exit_now()
    if not done:
        log.error("%s: failed while %s", name, what)
        exit_now(1)
    return done[0]


def _in_thread(work: Callable[[], object]) -> threading.Thread:
    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def exit_now(status: int = 0) -> NoReturn:
    """Exit without waiting for Zenoh's runtime threads (they may be stuck). The streams
    are flushed, not the logging handlers: a stuck thread may hold a handler's lock."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status)
