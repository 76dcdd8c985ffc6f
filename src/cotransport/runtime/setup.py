"""The service side of a run setup: the planner's query parsed, checked and answered."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, NamedTuple

import zenoh
from pydantic import ValidationError

from cotransport.errors import CotransportError
from cotransport.spec import RunSpec
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.services")

#: A run whose planner has been silent this long (s) may be replaced by another setup; until
#: then a setup for its robot is answered ``busy`` (one query cannot take a robot over).
ABANDONED_AFTER_S = 5.0


class RobotBusyError(CotransportError):
    """The robot is in a live run of another planner; the setup may be asked again."""


class RunSetup(NamedTuple):
    """A ``run_setup`` message, its specification validated as the planner's was."""

    robot: str
    run_id: str
    trials: list[int]  # the lanes: one robot per entry, each the trial it runs
    spec: RunSpec


def parse_setup(contract: Contract, payload: bytes) -> RunSetup:
    """Decode and validate a setup: the schema, then the whole RunSpec (cross-field rules,
    matrices that must be positive semi-definite), then its size: lanes × points at most
    :data:`~cotransport.spec.MAX_LANE_POINTS`.

    Raises:
        BadMessage: A check failed; ``field`` is ``spec.<name>`` for the spec's own.
    """
    message = contract.decode("run_setup", payload)
    try:
        spec = RunSpec.model_validate(message["spec"])
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(part) for part in ("spec", *error["loc"]))
        contract.rejected["run_setup"] += 1
        raise BadMessage("run_setup", where, str(error["msg"])) from None
    too_many = spec.lanes_refusal(len(message["trials"]))
    if too_many is not None:  # refused before any lane's memory is taken
        contract.rejected["run_setup"] += 1
        raise BadMessage("run_setup", "trials", too_many)
    return RunSetup(message["robot"], message["run_id"], list(message["trials"]), spec)


def answer_setup(
    query: zenoh.Query,
    contract: Contract,
    service: str,
    key_of: Callable[[str], str],
    start: Callable[[RunSetup], dict[str, Any]],
) -> None:
    """Reply to a run setup on ``key_of(robot)``: ``start(setup)`` returns the reply's extra
    fields; a bad setup (or one ``start`` refuses) is answered ``ok: false`` with why."""
    with query:  # always finalized: the planner must not wait for its timeout
        reply: dict[str, Any] = {"ok": False, "service": service}
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            setup = parse_setup(contract, payload)
            if str(query.key_expr) != key_of(setup.robot):
                raise BadMessage("run_setup", "robot", "does not match the key")
            reply = {
                "ok": True,
                "service": service,
                "spec_sha256": setup.spec.digest(),
                **start(setup),
            }
        except BadMessage as exc:
            contract.report(log, exc)
            reply["error"] = str(exc)[:2000]
        except RobotBusyError as exc:
            log.warning("setup refused: %s", exc)
            reply |= {"busy": True, "error": str(exc)[:2000]}
        except CotransportError as exc:
            log.warning("%s", exc)
            reply["error"] = str(exc)[:2000]
        query.reply(query.key_expr, contract.encode("setup_reply", reply))
