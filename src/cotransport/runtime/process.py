"""The life of a service process: stopping on signals, serving until told to stop."""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable
from typing import Protocol

import zenoh

log = logging.getLogger("cotransport.services")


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
) -> int:
    """The life of a service process: open the session, build the service on it, serve
    until SIGTERM or SIGINT, undeclare, close the session.

    Zenoh can block where a signal cannot interrupt it: ``zenoh.open`` waiting for a router
    that is not up, a close whose router is gone. Both run in a helper thread, so the
    process still exits promptly with status 0 on SIGTERM (a container runtime would
    otherwise SIGKILL it after its grace period).
    """
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stop = stop_on_signals()
    sessions: list[zenoh.Session] = []
    opened = _in_thread(lambda: sessions.append(zenoh.open(conf)))
    while opened.is_alive():
        if stop.wait(0.1):
            log.info("%s: stopped before reaching the Zenoh network", name)
            _exit_now()
    service = build(sessions[0])
    log.info("%s ready", name)
    stop.wait()

    def close() -> None:
        service.close()
        sessions[0].close()

    closing = _in_thread(close)
    closing.join(close_timeout_s)
    if closing.is_alive():
        log.warning("%s: Zenoh did not close within %.0f s; exiting", name, close_timeout_s)
        _exit_now()
    return 0


def _in_thread(work: Callable[[], object]) -> threading.Thread:
    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def _exit_now() -> None:
    """Exit 0 without waiting for Zenoh's runtime threads (they may be stuck)."""
    logging.shutdown()
    os._exit(0)
