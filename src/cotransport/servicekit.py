"""What the service shells share: stopping on signals, run setups, the simulated human."""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.closed_loop import human_generator
from cotransport.dare import sigma_from_q
from cotransport.disturbance import realized_reference, sample_disturbance
from cotransport.errors import CotransportError
from cotransport.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.messages import BadMessage, Contract
from cotransport.trajectories import trajectory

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


def answer_setup(
    query: zenoh.Query,
    contract: Contract,
    service: str,
    key_of: Callable[[str], str],
    start: Callable[[dict[str, Any]], dict[str, Any]],
) -> None:
    """Reply to a run setup on ``key_of(robot)``: ``start(setup)`` returns the reply's extra
    fields; a bad setup (or one ``start`` refuses) is answered ``ok: false`` with why."""
    with query:  # always finalized: the planner must not wait for its timeout
        reply: dict[str, Any] = {"ok": False, "service": service}
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            setup = contract.decode("run_setup", payload)
            if str(query.key_expr) != key_of(setup["robot"]):
                raise BadMessage("run_setup", "robot", "does not match the key")
            reply = {"ok": True, "service": service, **start(setup)}
        except CotransportError as exc:
            log.warning("%s", exc)
            reply["error"] = str(exc)
        query.reply(query.key_expr, contract.encode("setup_reply", reply))


def human_path(setup: dict[str, Any], kinematics: FetchKinematics) -> FloatArray:
    """The run's realized human path r (T, 6): the trajectory from the carry pose and the
    disturbance of (seed, trial), exactly as the in-process engine draws it."""
    start = kinematics.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    r_tilde = trajectory(setup["trajectory"], start).poses[: setup.get("n_points")]
    Sigma = sigma_from_q(setup["q"], setup["sigma"])
    rng = human_generator(setup["seed"], setup["trial"])
    return realized_reference(r_tilde, sample_disturbance(rng, Sigma, len(r_tilde)))
