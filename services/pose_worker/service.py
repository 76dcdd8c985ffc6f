"""Pose worker: a queryable that scores candidate batches with the core library.

Announces itself with a liveliness token ``cotransport/workers/<id>`` and serves
``cotransport/evaluate/<id>``: Zenoh does not balance queries among queryables, so the
planner addresses each worker and splits the candidates itself. Any number of workers, on
any machine that reaches the router.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import socket
import time
from collections.abc import Sequence

import zenoh

from cotransport.errors import ParameterError
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import ScoreError, score_candidates
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.wire import keys
from cotransport.wire.frames import Frame
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.pose_worker")


class PoseWorker:
    """Scores candidate blocks: the numerics of Algorithm 1, lines 4-8."""

    def __init__(self, worker_id: str, contract: Contract | None = None) -> None:
        self.worker_id = worker_id
        self.contract = contract or Contract()
        self.kinematics = FetchKinematics()
        self._weights: dict[bytes, CostWeights] = {}  # validated once per distinct problem
        self.served = 0

    def _problem(self, frame: Frame, i: int) -> CostWeights:
        """Problem ``i``'s weights, checked (PSD, PD) once per distinct problem."""
        kind, arrays = "candidate_request", frame.arrays
        matrices = [arrays[f"p{i}.{name}"] for name in ("Q", "R", "Sigma")]
        kappa = frame.header["problems"][i]["kappa"]
        key = b"".join(m.tobytes() for m in matrices) + repr(kappa).encode()
        weights = self._weights.get(key)
        if weights is None:
            try:
                weights = CostWeights(Q=matrices[0], R=matrices[1], Sigma=matrices[2], kappa=kappa)
            except ParameterError as exc:
                raise BadMessage(kind, f"p{i}.{exc.name}", exc.expected) from None
            if len(self._weights) > 64:
                self._weights.clear()
            self._weights[key] = weights
        return weights

    def evaluate(self, payload: bytes) -> bytes:
        """One request to one reply (raises BadMessage for a request that breaks the contract)."""
        started = time.perf_counter()
        frame = self.contract.decode_frame("candidate_request", payload)
        problems = frame.header["problems"]
        weights = [self._problem(frame, i) for i in range(len(problems))]
        costs = []
        for j, block in enumerate(frame.header["blocks"]):
            index = block["problem"]
            if index >= len(problems):
                raise BadMessage("candidate_request", f"blocks.{j}.problem", "no such problem")
            a = frame.arrays
            scores = score_candidates(
                self.kinematics,
                weights[index],
                a[f"b{j}.candidates"],
                a[f"b{j}.base_xy"],
                a[f"b{j}.theta0"],
                a[f"b{j}.r_horizon"],
                problems[index]["dt_s"],
                ScoreError(problems[index]["score_error"]),
            )
            costs.append((f"b{j}.costs", scores.cost))
        self.served += 1
        header = {
            "request_id": frame.header["request_id"],
            "worker": self.worker_id,
            "elapsed_us": (time.perf_counter() - started) * 1e6,
            "blocks": [{"trials": c.shape[0], "candidates": c.shape[1]} for _, c in costs],
        }
        return self.contract.encode_frame("candidate_reply", header, costs, check=False)

    def on_query(self, query: zenoh.Query) -> None:
        with query:  # always finalized: the planner must not wait for a timeout
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, self.evaluate(payload))
            except BadMessage as exc:
                self.contract.report(log, exc)
                refusal = {"ok": False, "service": self.worker_id, "error": str(exc)[:2000]}
                query.reply_err(self.contract.encode("error_reply", refusal))


def default_worker_id() -> str:
    """``<host>-<pid>``, with what an id may not hold in the host name replaced by '_'."""
    host = re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())[:48]
    return f"{host}-{os.getpid()}"


def worker_id_of(value: str | None) -> str:
    """A worker id from ``--id`` (default: :func:`default_worker_id`).

    Raises:
        ParameterError: not ``[A-Za-z0-9_-]{1,64}`` (the planner ignores such a token).
    """
    if value is None:
        return default_worker_id()
    if keys.WORKER_ID.fullmatch(value) is None:
        raise ParameterError("--id", keys.WORKER_ID.pattern, repr(value))
    return value


class PoseWorkerService:
    """A :class:`PoseWorker` on a session: its queryable and its liveliness token."""

    def __init__(self, session: zenoh.Session, worker_id: str) -> None:
        self.worker = PoseWorker(worker_id)
        key = keys.worker_evaluate(worker_id)
        self._queryable = session.declare_queryable(key, self.worker.on_query)
        self._token = session.liveliness().declare_token(keys.worker_token(worker_id))
        log.info("pose worker %s serving %s", worker_id, key)

    def close(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()
        log.info(
            "pose worker %s stopped after %d batches; %s",
            self.worker.worker_id, self.worker.served, self.worker.contract.summary(),
        )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-pose-worker", description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--id", default=None, help="worker id (default: host-pid)")
    args = parser.parse_args(argv)
    try:
        worker_id = worker_id_of(args.id)
    except ParameterError as exc:
        parser.error(str(exc))
    return serve(
        zenoh_config.from_args(args),
        f"pose worker {worker_id}",
        lambda session: PoseWorkerService(session, worker_id),
    )
