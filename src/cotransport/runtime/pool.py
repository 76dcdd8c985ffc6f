"""The pose-worker pool seen from the planner: discovery, partitioning, deadline, fallback.

Zenoh has no load balancing among queryables, so the planner tracks the live workers by
their liveliness tokens and splits each candidate set into one contiguous part per worker,
queried concurrently. A part whose reply has not arrived by the deadline (a dead, slow or
misbehaving worker) is scored in this process instead: no control step waits longer than
the deadline for the pool.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter
from typing import Any

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.planning import LocalScorer, ScoreError, Selection
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract, pack_array, unpack_array

log = logging.getLogger("cotransport.planner.workers")

LOCAL = "local"


class WorkerPool:
    """A :class:`~cotransport.numerics.planning.Scorer` that spreads candidates over pose workers.

    Args:
        session: An open Zenoh session.
        contract: Message validation.
        local: The in-process scorer used for parts no worker answered in time.
        deadline_s: How long a step waits for the workers (s), well inside τ.
        min_per_worker: Do not split below this many candidates per worker (tiny parts
            cost more in messaging than they save).
        max_workers: Use at most this many of the live workers (None: all).
    """

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        local: LocalScorer,
        deadline_s: float = 0.03,
        min_per_worker: int = 1,
        max_workers: int | None = None,
    ) -> None:
        self.session = session
        self.contract = contract
        self.local = local
        self.deadline_s = deadline_s
        self.min_per_worker = min_per_worker
        self.max_workers = max_workers
        self._live: set[str] = set()
        self._queriers: dict[str, zenoh.Querier] = {}
        self._problem_cache: tuple[object, object, dict[str, Any]] = (None, None, {})
        self._lock = threading.Lock()
        self.fallbacks: Counter[str] = Counter()  # worker -> parts scored locally instead
        self.last_sources: dict[str, list[int]] = {}
        self.last_deadline_met = True
        self._tokens = session.liveliness().declare_subscriber(
            keys.WORKERS, self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        worker = keys.worker_id_of(str(sample.key_expr))
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(worker)
            else:
                self._live.discard(worker)
                self._queriers.pop(worker, None)
        log.info(
            "worker %s %s", worker, "joined" if sample.kind == zenoh.SampleKind.PUT else "left"
        )

    def _problem(
        self, weights: CostWeights, dt_s: float, score_error: ScoreError
    ) -> dict[str, Any]:
        """The request's ``problem``, built once per run (the weights do not change)."""
        key = (dt_s, score_error)
        cached_weights, cached_key, _ = self._problem_cache
        if cached_weights is not weights or cached_key != key:
            problem = {
                "Q": pack_array(weights.Q),
                "R": pack_array(weights.R),
                "Sigma": pack_array(weights.Sigma),
                "kappa": weights.kappa,
                "dt_s": dt_s,
                "score_error": score_error.value,
            }
            self._problem_cache = (weights, key, problem)
        return self._problem_cache[2]

    def _querier(self, worker: str) -> zenoh.Querier:
        """A querier per worker: the key and the deadline are resolved once, not per step."""
        querier = self._queriers.get(worker)
        if querier is None:
            querier = self.session.declare_querier(
                keys.worker_evaluate(worker), timeout=self.deadline_s
            )
            self._queriers[worker] = querier
        return querier

    def live(self) -> list[str]:
        with self._lock:
            return sorted(self._live)

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Wait until at least n workers are live."""
        end = time.monotonic() + timeout_s
        while len(self.live()) < n:
            if time.monotonic() > end:
                return False
            time.sleep(0.01)
        return True

    def close(self) -> None:
        self._tokens.undeclare()
        for querier in self._queriers.values():
            querier.undeclare()
        self._queriers.clear()

    def __call__(
        self,
        weights: CostWeights,
        candidates: FloatArray,
        base_xy: FloatArray,
        theta0: FloatArray,
        r_horizon: FloatArray,
        dt_s: float,
        score_error: ScoreError,
    ) -> Selection:
        """Score one trial's candidates (trials = 1) on the pool."""
        started = time.monotonic()
        n = candidates.shape[1]
        workers = self.live()[: max(1, n // self.min_per_worker)][: self.max_workers]
        parts = [p for p in np.array_split(np.arange(n), max(1, len(workers))) if len(p)]
        if not workers:
            self.last_sources = {LOCAL: list(range(n))}
            self.last_deadline_met = True
            return self.local(weights, candidates, base_xy, theta0, r_horizon, dt_s, score_error)
        common: dict[str, Any] = {
            "problem": self._problem(weights, dt_s, score_error),
            "base_xy": pack_array(base_xy[0]),
            "theta0": pack_array(theta0[0]),
            "r_horizon": pack_array(r_horizon[0]),
        }
        pending = []
        for worker, part in zip(workers, parts, strict=False):
            request_id = uuid.uuid4().hex
            payload = self.contract.encode(
                "candidate_request",
                {**common, "request_id": request_id, "candidates": pack_array(candidates[0, part])},
                check=False,
            )
            replies = self._querier(worker).get(payload=payload)
            pending.append((worker, part, request_id, replies))

        costs = np.empty(n)
        best_u0: dict[int, FloatArray] = {}
        sources: dict[str, list[int]] = {}
        missed: list[tuple[str, np.ndarray]] = []
        for worker, part, request_id, replies in pending:
            answer = self._collect(worker, part, request_id, replies)
            if answer is None:
                missed.append((worker, part))
                continue
            part_costs, best, u0 = answer
            costs[part] = part_costs
            best_u0[int(part[best])] = u0
            sources[worker] = part.tolist()
        for worker, part in missed:  # late, dead or wrong: score here, this step still counts
            self.fallbacks[worker] += 1
            local = self.local(
                weights, candidates[:, part], base_xy, theta0, r_horizon, dt_s, score_error
            )
            costs[part] = local.costs[0]
            best_u0[int(part[local.best[0]])] = local.u0[0]
            sources.setdefault(LOCAL, []).extend(part.tolist())
        best = int(np.argmin(costs))
        self.last_sources = sources
        self.last_deadline_met = time.monotonic() - started <= self.deadline_s + 0.05
        return Selection(costs[None], np.array([best]), best_u0[best][None])

    def _collect(
        self, worker: str, part: np.ndarray, request_id: str, replies: Any
    ) -> tuple[FloatArray, int, FloatArray] | None:
        """The reply of one worker, or None (no reply before the deadline, an error, a reply
        that breaks the contract)."""
        for reply in replies:  # ends at the worker's reply or at the deadline
            if reply.ok is None:
                log.warning("worker %s: %s", worker, reply.err.payload.to_bytes()[:200])
                return None
            try:
                message = self.contract.decode("candidate_reply", reply.ok.payload.to_bytes())
                part_costs = unpack_array(
                    message["costs"], "candidate_reply", "costs", (len(part),), allow_inf=True
                )
                if message["request_id"] != request_id or message["best"] >= len(part):
                    raise BadMessage("candidate_reply", "request_id", "does not match the request")
            except BadMessage as exc:
                log.warning("worker %s: %s", worker, exc)
                return None
            return part_costs, int(message["best"]), np.asarray(message["u0"], dtype=np.float64)
        log.warning("worker %s: no reply within %.0f ms", worker, self.deadline_s * 1e3)
        return None
