"""The pose-worker pool seen from the planner: discovery, balancing, deadline, fallback, trust.

Zenoh has no load balancing among queryables, so the planner tracks the live workers by
their liveliness tokens and splits each call's candidate sets into one contiguous share
per worker, one request each, queried concurrently:

* **balance**: shares are sized by each worker's measured rate (candidate-steps per
  second, from its round trips: compute and transfer), and only as many workers are used
  as pay for their round trip: an experiment's step of hundreds of trials goes to all of
  them; a call this process scores faster than a worker's round trip (one robot's step)
  stays here (``local_choice``), else a small call goes to one worker, the workers taking
  turns;
* **deadline**: a share whose reply has not come in time (five times its predicted time,
  but at least ``deadline_s`` and at most ``max_deadline_s``: a realtime step never waits
  past τ; a lockstep one, :meth:`WorkerPool.lockstep`, longer) is scored in this process;
* **small hosts**: a worker's rate is learnt from its replies, and from its late ones too
  (it did less than its share in the time it had), so a slow worker gets shares it can
  answer in time, not exclusion; before its first reply it gets a small share
  (:data:`FIRST_RATE`). A worker gone or wrong, or late even on a small share
  (:data:`SMALL_SHARE`), is left out for a while (1 s, doubling to 30 s), then tried again;
* **trust**: only workers with a liveliness token are asked, on their own key; a reply is
  taken only if it answers the request it was sent for, with the shapes that were sent,
  and comes from the Zenoh session pinned by the worker's probe (the one session whose
  reply answered it; anything else answering the key, a queryable on
  ``cotransport/evaluate/**`` say, is ignored and counted; while several sessions answer
  the probe validly the worker is not asked, and probed again with a growing delay).
  Costs only rank candidates: the planner evaluates each winner itself, and some other
  candidates (:meth:`~cotransport.numerics.planning.Planner.select`), and reports a
  disagreement here as a fault, which excludes the worker for good (counted, shown in
  ``GET /workers``);
* **bounds**: whoever may declare a ``workers/*`` token could declare thousands. At most
  :data:`MAX_LIVE` tokens are kept (a new one takes the place of the oldest that never
  answered its probe, or is refused and counted), at most :data:`PROBES_AT_ONCE` probes
  run at once (a small pool of threads, one queued probe per worker), and what is known of
  a worker whose token went is kept for the :data:`MAX_LIVE` that left last, then dropped
  but for an exclusion, which is remembered for the :data:`MAX_EXCLUDED` latest.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter, OrderedDict, defaultdict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import zenoh

from cotransport.checks import FloatArray
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import (
    LOCAL,
    Block,
    BlockScores,
    LocalScorer,
    ScoreError,
    Scorer,
)
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract

log = logging.getLogger("cotransport.planner.workers")

#: A share's reply may take this many times its predicted time before it is scored here.
DEADLINE_FACTOR = 5.0
#: How long a late or vanished worker is left out: first, and at most (s).
BACKOFF_S = (1.0, 30.0)
#: Asking one more worker costs this fraction of a round trip (fan-out measured on the
#: 2-core machines: 2 workers' replies take 1.6-1.8 times one worker's).
FANOUT_COST = 0.7
#: Before a worker has replied: its assumed rate (candidate-steps per second) and latency,
#: on the slow side (a first request also pays for the worker's first validation).
DEFAULT_RATE = 1e6
DEFAULT_LATENCY_S = 2e-3
#: Until its first share is answered, a worker's share is sized at this rate at most: a
#: host of a twentieth of a core answers it in time, and its reply says its real rate.
FIRST_RATE = 5e4
#: A share of at most this much work (candidate-steps: a few robots' steps) that is late
#: means the worker cannot be used now; later than that on a larger share, only that its
#: rate was less than thought.
SMALL_SHARE = 256.0
#: A lockstep step waits at most this long for a share (s): no clock to keep, only a hung
#: worker to give up on.
LOCKSTEP_DEADLINE_S = 2.0
#: A late worker's deadlines grow by a factor up to this (what it was late for was its own
#: slowness or a moment's load, not a fault).
MAX_SLACK = 8.0
#: Weight of a new measurement in a worker's running estimates.
EWMA = 0.2
#: A call of at most this many candidates may stay here (a few robots' steps); a larger one
#: always goes to the workers, who compute while this process plans other lanes.
LOCAL_AT_MOST = 64
#: Scoring here before it has been measured: a call's fixed cost (s) and rate.
LOCAL_LATENCY_S = 1e-4
LOCAL_RATE = 1e6
#: The request a joining worker gets first: one candidate, H = 1, trivial weights.
PROBE = Block(
    CostWeights(Q=np.eye(6), R=np.eye(9), Sigma=np.zeros((3, 3))),
    np.zeros((1, 1, 8)), np.zeros((1, 2)), np.zeros((1, 8)), np.zeros((1, 2, 6)),
    0.1, ScoreError.CANDIDATE,
)  # fmt: skip
PROBE_TIMEOUT_S = 5.0
#: Live worker tokens kept at most (a deployment has a few workers a host).
MAX_LIVE = 128
#: Probes in flight at most: the threads of the probe pool.
PROBES_AT_ONCE = 4
#: Excluded workers remembered after their token went (a restart under the same id stays
#: excluded), the latest this many.
MAX_EXCLUDED = 1024


def unit_work(block: Block) -> float:
    """Work of one candidate of a block: the kernel's cost grows with H + 2 (FK and B, then
    one recursion step per horizon step)."""
    return float(block.r_horizon.shape[1] + 1)


def sizing_rate(stats: WorkerStats) -> float:
    """The rate a worker's next share is sized at: its own once measured, else no more
    than :data:`FIRST_RATE`."""
    return stats.rate if stats.measured else min(stats.rate, FIRST_RATE)


def _work(block: Block) -> float:
    return block.candidates.shape[0] * block.candidates.shape[1] * unit_work(block)


#: Rows of at most this many candidates are never split between workers.
SPLIT_ROWS_ABOVE = 64


@dataclass
class WorkerStats:
    """What the pool knows of one worker."""

    rate: float = DEFAULT_RATE  # candidate-steps per second a share moves at
    latency_s: float = DEFAULT_LATENCY_S  # a request's fixed cost: the round trip of a small one
    served: int = 0  # requests answered
    fallbacks: int = 0  # requests scored here instead (late, gone, or a bad reply)
    faults: int = 0  # costs that disagreed with the planner's evaluation
    misses: int = 0  # requests in a row it was late for or failed
    measured: bool = False  # a share of it was answered (its rate is its own, not assumed)
    slack: float = 1.0  # its deadlines' factor: doubled when it was late, 1 when in time
    benched_until: float = 0.0  # monotonic time until which it is left out
    backoff_s: float = BACKOFF_S[0]
    faulty: str = ""  # why it is excluded for good (empty: it is not)
    replier: str = ""  # Zenoh id of the session that answered its probe, alone
    probing: bool = False  # a probe is in flight
    probe_after: float = 0.0  # monotonic time of its next probe while not pinned
    probed: threading.Event = field(default_factory=threading.Event)  # first round trip done


class Piece(NamedTuple):
    """Candidates ``cands`` of rows ``rows`` of block ``block``."""

    block: int
    rows: slice
    cands: slice

    def of(self, blocks: Sequence[Block]) -> Block:
        block = blocks[self.block].rows(self.rows)
        return block._replace(candidates=block.candidates[:, self.cands])

    def work(self, blocks: Sequence[Block]) -> float:
        block = self.of(blocks)
        return block.candidates.shape[0] * block.candidates.shape[1] * unit_work(block)


#: The probe's one piece: the whole of its one block.
PROBE_PIECES = [Piece(0, slice(None), slice(None))]


def pieces_between(blocks: Sequence[Block], start: float, end: float) -> list[Piece]:
    """The pieces of the work range [start, end) of the blocks laid end to end (in units of
    :func:`unit_work`), cut at candidate boundaries, at row boundaries for small rows."""
    out, offset = [], 0.0
    for i, block in enumerate(blocks):
        k, n = block.candidates.shape[:2]
        unit = unit_work(block)
        size = k * n * unit
        lo, hi = max(start, offset) - offset, min(end, offset + size) - offset
        offset += size
        if lo >= hi:
            continue
        step = unit if n > SPLIT_ROWS_ABOVE else n * unit  # one candidate or one row
        first, last = round(lo / step), round(hi / step)
        if n <= SPLIT_ROWS_ABOVE:
            if first < last:
                out.append(Piece(i, slice(first, last), slice(None)))
            continue
        while first < last:  # candidate indices first..last-1 of the flattened block
            row, col = divmod(first, n)
            stop = min(last, (row + 1) * n)
            whole = col == 0 and stop - first == n
            rows_end = row + 1 + (0 if not whole else (last - stop) // n)
            if whole:
                out.append(Piece(i, slice(row, rows_end), slice(None)))
                first = rows_end * n
            else:
                out.append(Piece(i, slice(row, row + 1), slice(col, stop - row * n)))
                first = stop
    return out


class WorkerPool:
    """A :class:`~cotransport.numerics.planning.Scorer` that spreads blocks over pose workers.

    Args:
        session: An open Zenoh session.
        contract: Message validation.
        kinematics: The model for scoring here (shares no worker answered in time).
        deadline_s: The least time a share may take before it is scored here (s).
        max_deadline_s: The most (s): inside τ, with room for scoring the share here.
        max_workers: Use at most this many of the live workers (None: all).
        local_choice: Score a call here when that takes less than a worker's round trip
            (False: always ask a usable worker, to exercise or measure the workers).
        spread: Split every call over every usable worker, not only as many as pay for
            their round trips (to exercise or measure them all).
    """

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        kinematics: FetchKinematics,
        deadline_s: float = 0.03,
        max_deadline_s: float = 0.08,
        max_workers: int | None = None,
        local_choice: bool = True,
        spread: bool = False,
    ) -> None:
        self.session = session
        self.contract = contract
        self.local = LocalScorer(kinematics)
        self.deadline_s = deadline_s
        self.max_deadline_s = max(max_deadline_s, deadline_s)
        self.max_workers = max_workers
        self.stats: dict[str, WorkerStats] = {}
        self.local_choice = local_choice
        self.spread = spread
        self.local_stats = WorkerStats(rate=LOCAL_RATE, latency_s=LOCAL_LATENCY_S)
        self.local_parts = 0  # calls scored here because no worker was usable
        self.kept_local = 0  # calls scored here because that was predicted faster
        self.impostors = 0  # replies from a session other than the worker's, ignored
        self.tokens_refused = 0  # tokens beyond MAX_LIVE, none of them replaceable
        self._live: dict[str, None] = {}  # in the order they joined
        self._excluded: OrderedDict[str, str] = OrderedDict()  # gone workers' faults
        self._waiting: OrderedDict[str, None] = OrderedDict()  # tokens with no room yet
        self._departed: OrderedDict[str, None] = OrderedDict()  # left, stats still kept
        self._busy: dict[str, float] = defaultdict(float)  # work in flight per worker
        self._turn = 0
        self._lock = threading.Lock()
        self._probes = ThreadPoolExecutor(PROBES_AT_ONCE, thread_name_prefix="worker-probe")
        self._tokens = session.liveliness().declare_subscriber(
            keys.WORKERS, self._on_token, history=True
        )

    # ------------------------------------------------------------------ discovery

    def _on_token(self, sample: zenoh.Sample) -> None:
        worker = keys.worker_id_of(str(sample.key_expr))
        if keys.WORKER_ID.fullmatch(worker) is None:
            with self._lock:
                self.tokens_refused += sample.kind == zenoh.SampleKind.PUT
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if joined:
                admitted = self._admit(worker)
            else:
                self._leave(worker)
                admitted = self._admit_waiting()
        log.info("worker %s %s", worker, "joined" if joined else "left")
        for name, stats in admitted:
            self._probes.submit(self._probe, name, stats)

    def _admit(self, worker: str, new: bool = True) -> list[tuple[str, WorkerStats]]:
        """(holds _lock) Keep a worker whose token came, if there is room or the oldest
        token that never answered its probe (and has none queued) makes room; else it waits
        (the newest :data:`MAX_LIVE` of those that wait), counted if ``new``. Returns the
        workers to probe."""
        if worker not in self._live and len(self._live) >= MAX_LIVE:
            victim = next((w for w in self._live if self._unanswered(w)), None)
            if victim is None:
                self.tokens_refused += new
                self._waiting.pop(worker, None)
                self._waiting[worker] = None
                while len(self._waiting) > MAX_LIVE:
                    self._waiting.popitem(last=False)
                if new and (self.tokens_refused in (1, 10, 100) or self.tokens_refused % 1000 == 0):
                    log.warning("%d worker tokens refused: %d live", self.tokens_refused, MAX_LIVE)
                return []
            self._leave(victim)
        self._waiting.pop(worker, None)
        self._departed.pop(worker, None)
        self._live[worker] = None
        stats = self.stats.setdefault(worker, WorkerStats())
        stats.faulty = stats.faulty or self._excluded.pop(worker, "")
        stats.benched_until, stats.backoff_s = 0.0, BACKOFF_S[0]
        stats.probed = threading.Event()
        stats.replier, stats.probing = "", True  # a new process: pinned anew
        return [(worker, stats)]

    def _unanswered(self, worker: str) -> bool:
        """(holds _lock) Whether a live worker never answered its probe and has none queued."""
        stats = self.stats[worker]
        return not (stats.replier or stats.probing)

    def _admit_waiting(self) -> list[tuple[str, WorkerStats]]:
        """(holds _lock) The newest waiting token, kept if it may be now."""
        if not self._waiting:
            return []
        worker, _ = self._waiting.popitem()
        return self._admit(worker, new=False)

    def _leave(self, worker: str) -> None:
        """(holds _lock) A worker whose token went: what is known of it is kept for the
        :data:`MAX_LIVE` that left last (``GET /workers`` after a restart), then dropped,
        but for its exclusion (remembered for the :data:`MAX_EXCLUDED` latest)."""
        self._waiting.pop(worker, None)
        self._busy.pop(worker, None)
        if self._live.pop(worker, 0) is None:
            self._departed[worker] = None
        while len(self._departed) > MAX_LIVE:
            gone, _ = self._departed.popitem(last=False)
            stats = self.stats.pop(gone, None)
            if stats is not None and stats.faulty:
                self._excluded[gone] = stats.faulty
                self._excluded.move_to_end(gone)
                while len(self._excluded) > MAX_EXCLUDED:
                    self._excluded.popitem(last=False)

    def _probe(self, worker: str, stats: WorkerStats) -> None:
        """A first request of one candidate: it opens the route to the worker (a new
        route's first request can take tens of ms), measures its round trip, and pins the
        Zenoh session whose reply answers it (every reply is read): from then on only that
        session's replies count. No valid reply, or valid ones from several sessions (some
        other service answers the worker's key too): the worker is not asked, and probed
        again later."""
        one, pieces = [PROBE], PROBE_PIECES
        valid: dict[str, tuple[float, float]] = {}  # session -> round trip, compute time
        work = 0.0
        try:
            request_id, sent_at, replies = self._send(worker, one, pieces, PROBE_TIMEOUT_S)
            work = sum(p.work(one) for p in pieces)
            for reply in replies:  # every session's, until the query ends
                if reply.ok is None:
                    continue
                try:
                    _, elapsed_s = self._costs_of(reply, request_id, one, pieces)
                except BadMessage:
                    continue
                valid.setdefault(_replier(reply), (time.monotonic() - sent_at, elapsed_s))
        except zenoh.ZError as exc:
            log.warning("worker %s: probe not sent: %s", worker, exc)
        pinned = len(valid) == 1 and "" not in valid
        with self._lock:
            stats.probing = False
            if pinned:
                stats.replier = next(iter(valid))
            else:
                if worker in self._live:  # else gone: nothing is kept of it
                    self._busy[worker] -= work
                stats.probe_after = time.monotonic() + stats.backoff_s
                stats.backoff_s = min(2 * stats.backoff_s, BACKOFF_S[1])
        if pinned:  # its round trip is learnt as any request's
            round_trip_s, elapsed_s = next(iter(valid.values()))
            self._account(worker, "ok", round_trip_s, one, pieces, elapsed_s)
        if len(valid) > 1:
            log.warning(
                "worker %s: several sessions answer its key (%s); not asked, probed again",
                worker, ", ".join(sorted(valid)),
            )  # fmt: skip
        elif not stats.replier:
            log.warning("worker %s: no valid answer to its probe; probed again later", worker)
        stats.probed.set()
        if not pinned:  # it may make room for a token that waits
            with self._lock:
                admitted = self._admit_waiting()
            for name, waiting in admitted:
                self._probes.submit(self._probe, name, waiting)

    def live(self) -> list[str]:
        """Workers with a liveliness token, by id."""
        with self._lock:
            return sorted(self._live)

    def usable(self) -> list[str]:
        """Live workers that are neither faulty nor benched, the one that would be free
        first first (what it has in flight over its rate; equals take turns)."""
        now = time.monotonic()
        with self._lock:
            ok = sorted(
                w
                for w in self._live
                if not self.stats[w].faulty
                and self.stats[w].replier
                and self.stats[w].benched_until <= now
            )
            again = [
                w
                for w in self._live
                if not (self.stats[w].replier or self.stats[w].probing)
                and self.stats[w].probe_after <= now
            ]
            for w in again:
                self.stats[w].probing = True
            self._turn += 1
            if ok:
                turn = self._turn % len(ok)
                ok = ok[turn:] + ok[:turn]
            ok.sort(key=lambda w: self._busy[w] / self.stats[w].rate)  # stable: turns stay
            probes = [(w, self.stats[w]) for w in again]
        for w, stats in probes:  # not pinned yet: probed again, asked once pinned
            self._probes.submit(self._probe, w, stats)
        return ok[: self.max_workers]

    def wait_for(self, n: int, timeout_s: float) -> bool:
        """Wait until at least n workers are live, and their first round trips are done."""
        end = time.monotonic() + timeout_s
        while len(self.live()) < n:
            if time.monotonic() > end:
                return False
            time.sleep(0.01)
        with self._lock:
            probed = [self.stats[w].probed for w in self._live]
        return all(p.wait(max(0.0, end - time.monotonic())) for p in probed)

    def close(self) -> None:
        self._tokens.undeclare()
        self._probes.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------------ trust

    def fault(self, origin: str, reason: str) -> None:
        """The planner's evaluation disagreed with a cost from ``origin``: exclude it."""
        with self._lock:
            stats = self.stats.get(origin)
            if stats is None:
                return
            stats.faults += 1
            stats.faulty = reason[:200]
        log.error("worker %s excluded: %s", origin, reason)

    # ------------------------------------------------------------------ scoring

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]:
        """Every block's costs, from the workers where they answer in time (a realtime
        step's: within ``max_deadline_s``), else from here."""
        return self.score(blocks, self.max_deadline_s)

    @property
    def lockstep(self) -> Scorer:
        """This pool for lockstep runs (an experiment's batches): the same workers and
        what is known of them, a share waiting up to :data:`LOCKSTEP_DEADLINE_S` (a
        small host's reply is worth waiting for when no clock runs)."""
        return _Lockstep(self)

    def score(self, blocks: Sequence[Block], max_deadline_s: float) -> list[BlockScores]:
        """Every block's costs, a share waiting at most ``max_deadline_s``."""
        shares = self._shares(blocks)
        if not shares:  # no worker to ask, or none worth asking
            started = time.perf_counter()
            scores = self.local(blocks)
            self._learn_local(sum(_work(b) for b in blocks), started)
            return scores
        costs = [np.empty(b.candidates.shape[:2]) for b in blocks]
        origin = [np.zeros(b.candidates.shape[:2], dtype=np.intp) for b in blocks]
        origins = [LOCAL]
        pending = [(w, pieces, self._deadline(t, max_deadline_s)) for w, pieces, t in shares]
        sent = [(w, pieces, d, *self._send(w, blocks, pieces, d)) for w, pieces, d in pending]
        missed: list[Piece] = []
        for worker, pieces, deadline_s, request_id, sent_at, replies in sent:
            answer = self._collect(worker, blocks, pieces, request_id, sent_at, replies, deadline_s)
            if answer is None:
                missed += pieces
                continue
            origins.append(worker)
            for piece, part in zip(pieces, answer, strict=True):
                costs[piece.block][piece.rows, piece.cands] = part
                origin[piece.block][piece.rows, piece.cands] = len(origins) - 1
        started = time.perf_counter()
        for piece in missed:  # late, gone or wrong: scored here, the step still counts
            costs[piece.block][piece.rows, piece.cands] = self.local.score(piece.of(blocks)).cost
        if missed:
            self._learn_local(sum(p.work(blocks) for p in missed), started)
        return [BlockScores(c, None, o, tuple(origins)) for c, o in zip(costs, origin, strict=True)]

    def _learn_local(self, work: float, started: float) -> None:
        with self._lock:
            self._learn(self.local_stats, work, time.perf_counter() - started, 0.0)

    def _deadline(self, predicted_s: float, max_deadline_s: float) -> float:
        return min(max(self.deadline_s, DEADLINE_FACTOR * predicted_s), max_deadline_s)

    def _shares(self, blocks: Sequence[Block]) -> list[tuple[str, list[Piece], float]]:
        """(worker, pieces, predicted seconds) for the workers worth asking."""
        workers = self.usable()
        if not workers:
            self.local_parts += 1
            return []
        with self._lock:
            stats = [self.stats[w] for w in workers]
        total = sum(_work(b) for b in blocks)
        # as many workers as pay: each adds a fraction of a round trip, takes a share of work
        best_m, best_t = 1, float("inf")
        for m in range(1, len(workers) + 1):
            rate = sum(s.rate for s in stats[:m])
            t = max(s.latency_s for s in stats[:m]) * (1 + FANOUT_COST * (m - 1)) + total / rate
            if t < best_t * 0.95 or self.spread:  # a worker more must save 5 %
                best_m, best_t = m, t
        # a small call done here before a worker's reply could be back stays here
        here = self.local_stats
        small = sum(b.candidates.shape[0] * b.candidates.shape[1] for b in blocks) <= LOCAL_AT_MOST
        if self.local_choice and small and here.latency_s + total / here.rate < stats[0].latency_s:
            self.kept_local += 1
            return []
        rates = np.array([sizing_rate(s) for s in stats[:best_m]])
        bounds = np.concatenate([[0.0], np.cumsum(rates / rates.sum()) * total])
        bounds[-1] = total
        out = []
        for worker, s, start, end in zip(workers, stats, bounds[:-1], bounds[1:], strict=False):
            pieces = pieces_between(blocks, float(start), float(end))
            if pieces:
                share = sum(p.work(blocks) for p in pieces)
                out.append((worker, pieces, s.slack * (s.latency_s + share / sizing_rate(s))))
        return out

    def _send(
        self, worker: str, blocks: Sequence[Block], pieces: list[Piece], timeout_s: float
    ) -> tuple[str, float, Any]:
        request_id = uuid.uuid4().hex
        problems: list[tuple[CostWeights, float, str]] = []
        header_blocks, arrays = [], []
        for j, piece in enumerate(pieces):
            block = piece.of(blocks)
            problem = (block.weights, block.dt_s, block.score_error.value)
            index = next((i for i, p in enumerate(problems) if _same(p, problem)), len(problems))
            if index == len(problems):
                problems.append(problem)
            k, n = block.candidates.shape[:2]
            header_blocks.append(
                {
                    "problem": index,
                    "trials": k,
                    "candidates": n,
                    "horizon": block.r_horizon.shape[1] - 1,
                }
            )
            arrays += [
                (f"b{j}.candidates", block.candidates),
                (f"b{j}.base_xy", block.base_xy),
                (f"b{j}.theta0", block.theta0),
                (f"b{j}.r_horizon", block.r_horizon),
            ]
        head = [
            (f"p{i}.{name}", matrix)
            for i, (w, _, _) in enumerate(problems)
            for name, matrix in (("Q", w.Q), ("R", w.R), ("Sigma", w.Sigma))
        ]
        header = {
            "request_id": request_id,
            "problems": [
                {"kappa": w.kappa, "dt_s": dt_s, "score_error": error}
                for w, dt_s, error in problems
            ],
            "blocks": header_blocks,
        }
        payload = self.contract.encode_frame(
            "candidate_request", header, [*head, *arrays], check=False
        )
        with self._lock:
            if worker in self._live:  # else gone (a probe queued before it left)
                self._busy[worker] += sum(p.work(blocks) for p in pieces)
        sent_at = time.monotonic()
        key = keys.worker_evaluate(worker)
        # Every reply, not one per key (Zenoh's default): an impostor's must not hide the
        # worker's.
        replies = self.session.get(
            key, payload=payload, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE
        )
        return request_id, sent_at, replies

    def _costs_of(
        self, reply: Any, request_id: str, blocks: Sequence[Block], pieces: list[Piece]
    ) -> tuple[list[FloatArray], float]:
        """A reply's costs of each piece and its compute time; raises BadMessage for one
        that breaks the contract or answers another request."""
        frame = self.contract.decode_frame("candidate_reply", reply.ok.payload.to_bytes())
        if frame.header["request_id"] != request_id:
            raise BadMessage("candidate_reply", "request_id", "not the request's")
        shapes = [p.of(blocks).candidates.shape[:2] for p in pieces]
        got = [(b["trials"], b["candidates"]) for b in frame.header["blocks"]]
        if got != shapes:
            raise BadMessage("candidate_reply", "blocks", f"{got}, sent {shapes}")
        costs = [frame.arrays[f"b{j}.costs"] for j in range(len(pieces))]
        return costs, frame.header["elapsed_us"] * 1e-6

    def _collect(
        self,
        worker: str,
        blocks: Sequence[Block],
        pieces: list[Piece],
        request_id: str,
        sent_at: float,
        replies: Any,
        deadline_s: float,
    ) -> list[FloatArray] | None:
        """The costs of each piece from one worker's reply, or None (none in time, an error,
        a reply that breaks the contract or answers another request). A query that ends at
        its deadline with no reply at all (unconsolidated, Zenoh may say nothing of the
        timeout) was late, not gone."""
        answer, why, elapsed_s, late = None, "gone (no reply)", 0.0, False
        stats = self.stats.get(worker) or WorkerStats()  # gone long ago: nothing kept
        for reply in replies:  # ends at the worker's reply or at the timeout
            error = reply.err.payload.to_bytes()[:200] if reply.ok is None else b""
            if error == b"Timeout":  # Zenoh's, from whichever session timed it out (a router)
                late, why = True, "no reply in time"
                continue  # the query's end, or an impostor's: the worker's may still come
            replier = _replier(reply)
            if replier and stats.replier and replier != stats.replier:
                with self._lock:
                    self.impostors += 1
                continue
            if reply.ok is None:
                why = f"error reply {error!r}"
                break
            try:
                answer, elapsed_s = self._costs_of(reply, request_id, blocks, pieces)
                late = False
            except BadMessage as exc:
                why, late = str(exc), False
            break
        round_trip_s = time.monotonic() - sent_at
        if answer is None and why == "gone (no reply)" and round_trip_s >= 0.9 * deadline_s:
            late, why = True, "no reply in time"
        outcome = "ok" if answer is not None else "late" if late else "failed"
        self._account(worker, outcome, round_trip_s, blocks, pieces, elapsed_s)
        if answer is None:
            log.warning("worker %s: %s; its share is scored here", worker, why)
        return answer

    def _account(
        self,
        worker: str,
        outcome: str,
        round_trip_s: float,
        blocks: Sequence[Block],
        pieces: list[Piece],
        elapsed_s: float,
    ) -> None:
        """Update what is known of a worker after a request: ``ok``, ``late`` (its next
        share's deadline doubles, up to ``max_deadline_s``) or ``failed`` (gone, a bad
        reply). A failed worker, or one late twice in a row, is left out for a while; one
        late reply alone (a cold start, a busy moment) is not."""
        done = sum(p.work(blocks) for p in pieces)
        with self._lock:
            stats = self.stats.get(worker)
            if stats is None:  # its token went long ago: nothing is kept of it
                return
            if worker in self._live:  # else its work in flight went with its token
                self._busy[worker] -= done
            if outcome != "ok":
                stats.fallbacks += 1
                stats.misses += 1
                small = done <= SMALL_SHARE
                if outcome == "late":  # its next share is smaller, with a longer deadline
                    stats.slack = min(2 * stats.slack, MAX_SLACK)
                    stats.rate = min(stats.rate, done / max(round_trip_s, 1e-6))
                # once late is a cold start; late again on a small share, it cannot help now
                if outcome == "failed" or (stats.misses >= 2 and small):
                    stats.benched_until = time.monotonic() + stats.backoff_s
                    stats.backoff_s = min(2 * stats.backoff_s, BACKOFF_S[1])
                return
            stats.misses, stats.slack = 0, 1.0
            stats.served += 1
            stats.backoff_s = BACKOFF_S[0]
            first = not stats.measured and pieces is not PROBE_PIECES
            self._learn(stats, done, round_trip_s, elapsed_s, 1.0 if first else EWMA)
            stats.measured = stats.measured or first

    @staticmethod
    def _learn(
        stats: WorkerStats, done: float, seconds: float, elapsed_s: float, weight: float = EWMA
    ) -> None:
        """A call's time is a fixed latency (learnt from small calls: the probe, one
        robot's steps) plus what grows with the work: compute and, for a worker, the bytes
        both ways. The rate is the work over the latter, so it is the rate a share of this
        size gets, not the kernel's alone; ``weight`` is that of this call's (1 for a
        worker's first share: what was assumed before is forgotten)."""
        if done < stats.rate * stats.latency_s:  # small: mostly latency
            stats.latency_s += EWMA * (seconds - stats.latency_s)
        growing = max(seconds - stats.latency_s, elapsed_s, 1e-6)
        stats.rate += weight * (done / growing - stats.rate)

    def counts(self) -> dict[str, Counter[str]]:
        """Per worker: requests served, fallbacks and faults."""
        with self._lock:
            return {
                w: Counter(served=s.served, fallbacks=s.fallbacks, faults=s.faults)
                for w, s in self.stats.items()
            }


class _Lockstep:
    """:attr:`WorkerPool.lockstep`."""

    def __init__(self, pool: WorkerPool) -> None:
        self.pool = pool

    def __call__(self, blocks: Sequence[Block]) -> list[BlockScores]:
        return self.pool.score(blocks, max(LOCKSTEP_DEADLINE_S, self.pool.max_deadline_s))

    def fault(self, origin: str, reason: str) -> None:
        self.pool.fault(origin, reason)


def _replier(reply: Any) -> str:
    """The Zenoh id of the session that sent ``reply`` ("" when Zenoh does not say: a
    timeout)."""
    replier = getattr(reply, "replier_id", None)
    return str(replier.zid) if replier is not None else ""


def _same(a: tuple[CostWeights, float, str], b: tuple[CostWeights, float, str]) -> bool:
    """One problem: the same weights object, period and e₀ rule."""
    return a[0] is b[0] and a[1:] == b[1:]
