"""The service side of a run setup: answering the planner's query, the run's simulated human."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.errors import CotransportError
from cotransport.numerics.dare import sigma_from_q
from cotransport.numerics.human import human_path
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.trajectories import trajectory
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.services")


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


def setup_human_path(setup: dict[str, Any], kinematics: FetchKinematics) -> FloatArray:
    """The run's realized human path r (T, 6): the trajectory from the carry pose and the
    disturbance of (seed, trial), exactly as the in-process engine draws it."""
    start = kinematics.ee_pose(np.zeros(2), np.array(CARRY_POSTURE))
    r_tilde = trajectory(setup["trajectory"], start).poses[: setup.get("n_points")]
    Sigma = sigma_from_q(setup["q"], setup["sigma"])
    return human_path(r_tilde, Sigma, setup["seed"], setup["trial"])
