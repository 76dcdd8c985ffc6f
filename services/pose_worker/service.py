"""Pose worker: a queryable that scores candidate batches with the core library.

Announces itself with a liveliness token ``cotransport/workers/<id>`` and serves
``cotransport/evaluate/<id>``: Zenoh does not balance queries among queryables, so the
planner addresses each worker and splits the candidates itself. Any number of workers, on
any machine that reaches the router.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from cotransport.errors import ParameterError
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import ScoreError, score_candidates
from cotransport.runtime import zenoh_config
from cotransport.runtime.process import serve
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract, pack_array, unpack_array

log = logging.getLogger("cotransport.pose_worker")


class PoseWorker:
    """Scores candidate batches: the numerics of Algorithm 1, lines 4-8."""

    def __init__(self, worker_id: str, contract: Contract | None = None) -> None:
        self.worker_id = worker_id
        self.contract = contract or Contract()
        self.kinematics = FetchKinematics()
        self._weights: dict[str, CostWeights] = {}  # validated once per distinct problem
        self.served = 0

    def _problem(self, problem: dict[str, Any]) -> CostWeights:
        """The run's weights, validated (PSD, PD) once per distinct problem."""
        kind = "candidate_request"
        key = json.dumps(problem, sort_keys=True)
        weights = self._weights.get(key)
        if weights is None:
            try:
                weights = CostWeights(
                    Q=unpack_array(problem["Q"], kind, "problem.Q", (6, 6)),
                    R=unpack_array(problem["R"], kind, "problem.R", (9, 9)),
                    Sigma=unpack_array(problem["Sigma"], kind, "problem.Sigma", (3, 3)),
                    kappa=problem["kappa"],
                )
            except ParameterError as exc:
                raise BadMessage(kind, f"problem.{exc.name}", exc.expected) from None
            if len(self._weights) > 64:
                self._weights.clear()
            self._weights[key] = weights
        return weights

    def evaluate(self, payload: bytes) -> bytes:
        """One request to one reply (raises BadMessage for a request that breaks the contract)."""
        started = time.perf_counter()
        kind = "candidate_request"
        request = self.contract.decode(kind, payload)
        weights = self._problem(request["problem"])
        candidates = unpack_array(request["candidates"], kind, "candidates", (None, 8))
        if candidates.shape[0] == 0:
            raise BadMessage(kind, "candidates", "empty batch")
        r_horizon = unpack_array(request["r_horizon"], kind, "r_horizon", (None, 6))
        if not 2 <= len(r_horizon) <= 101:
            raise BadMessage(kind, "r_horizon", f"{len(r_horizon)} poses, expected 2 to 101")
        scores = score_candidates(
            self.kinematics,
            weights,
            candidates[None],
            unpack_array(request["base_xy"], kind, "base_xy", (2,))[None],
            unpack_array(request["theta0"], kind, "theta0", (8,))[None],
            r_horizon[None],
            request["problem"]["dt_s"],
            ScoreError(request["problem"]["score_error"]),
        )
        best = int(np.argmin(scores.cost[0]))
        self.served += 1
        return self.contract.encode(
            "candidate_reply",
            {
                "request_id": request["request_id"],
                "worker": self.worker_id,
                "costs": pack_array(scores.cost[0]),
                "best": best,
                "u0": scores.u0[0, best].tolist(),
                "elapsed_us": (time.perf_counter() - started) * 1e6,
            },
            check=False,
        )

    def on_query(self, query: zenoh.Query) -> None:
        with query:  # always finalized: the planner must not wait for a timeout
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, self.evaluate(payload))
            except BadMessage as exc:
                log.warning(
                    "%s (rejected so far: %d)", exc, self.contract.rejected["candidate_request"]
                )
                query.reply_err(str(exc).encode())


def default_worker_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}"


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
            "pose worker %s stopped after %d batches", self.worker.worker_id, self.worker.served
        )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cotransport-pose-worker", description=__doc__)
    zenoh_config.add_arguments(parser)
    parser.add_argument("--id", default=None, help="worker id (default: host-pid)")
    args = parser.parse_args(argv)
    worker_id = args.id or default_worker_id()
    return serve(
        zenoh_config.from_args(args),
        f"pose worker {worker_id}",
        lambda session: PoseWorkerService(session, worker_id),
    )
