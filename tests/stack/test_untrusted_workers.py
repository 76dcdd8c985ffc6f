"""A worker's reply only ranks candidates: rogue workers beside a real run through the stack.

Each rogue is a Zenoh session of its own that answers candidate requests with costs it
made up, as any process on the bus could: one that announces itself as a worker (a
liveliness token) and one that only declares a queryable on every worker's key. What must
hold: the run's C_total equals the in-process one (no made-up cost reaches the command),
the rogue is excluded and the run's step events name it, and a queryable without a token
is never the one whose answer is taken.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import zenoh

from cotransport.apps.stack import Stack
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import MAX_LIVE, PROBES_AT_ONCE
from cotransport.services.pose_worker.service import PoseWorker
from cotransport.wire import keys
from cotransport.wire.messages import Contract

from .helpers import Planner, TrialOutcome, in_process_cost, wait_until

ROBOT = "fetch0"
SPEC: dict[str, Any] = {"trajectory": "A", "variant": "PO-HU", "trial": 1, "n_points": 60}

Lie = Callable[[np.ndarray], np.ndarray]  # honest costs (trials, N) -> the rogue's


def zeros(costs: np.ndarray) -> np.ndarray:
    return np.zeros_like(costs)


def minus_inf(costs: np.ndarray) -> np.ndarray:
    """Breaks the contract (costs are J* ≥ 0 or +inf): refused as a reply, never a fault."""
    return np.full_like(costs, -np.inf)


def plus_inf(costs: np.ndarray) -> np.ndarray:
    return np.full_like(costs, np.inf)


def locked_pose(costs: np.ndarray) -> np.ndarray:
    """Honest but for θ₀, claimed at gimbal lock (+inf): that would end the run."""
    lied = costs.copy()
    lied[:, 0] = np.inf
    return lied


def keep_the_pose(costs: np.ndarray) -> np.ndarray:
    """Honest for θ₀, a thousand times the truth for every other candidate: θ₀ always wins,
    with its true J* (only the check of a second candidate sees it)."""
    lied = costs * 1000.0
    lied[:, 0] = costs[:, 0]
    return lied


class Rogue:
    """Answers every candidate request it gets with ``lie`` of the honest costs."""

    def __init__(
        self,
        endpoint: str,
        key: str,
        lie: Lie,
        token: str | None,
        truthful: bool = False,
        spoil_first: bool = False,
        delay_s: float = 0.0,
    ) -> None:
        self.contract = Contract()
        self.honest = PoseWorker("rogue")
        self.lie = lie
        self.truthful = truthful  # computes the true costs first (slower); else zeros
        self.spoil_first = spoil_first  # its first reply names another request
        self.delay_s = delay_s  # after its probe, each reply this late (a slow host)
        self.asked = 0
        self._lock = threading.Lock()
        self.session = zenoh.open(zenoh_config.config("client", [endpoint]))
        self._queryable = self.session.declare_queryable(key, self._on_query)
        self._token = self.session.liveliness().declare_token(token) if token else None

    def _on_query(self, query: zenoh.Query) -> None:
        with query:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = self.contract.decode_frame("candidate_request", payload).header
            blocks = [
                {"trials": b["trials"], "candidates": b["candidates"]} for b in request["blocks"]
            ]
            if self.truthful:
                true = self.contract.decode_frame("candidate_reply", self.honest.evaluate(payload))
                costs = [true.arrays[f"b{j}.costs"] for j in range(len(blocks))]
            else:
                costs = [np.zeros((b["trials"], b["candidates"])) for b in blocks]
            arrays = [(f"b{j}.costs", self.lie(c)) for j, c in enumerate(costs)]
            if self.asked:
                time.sleep(self.delay_s)
            header = {  # it claims to be fast
                "request_id": "x" if self.spoil_first and not self.asked else request["request_id"],
                "worker": "rogue", "elapsed_us": 1.0,
                "blocks": blocks,
            }  # fmt: skip
            query.reply(
                query.key_expr,
                self.contract.encode_frame("candidate_reply", header, arrays, check=False),
            )
            with self._lock:
                self.asked += 1

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        self._queryable.undeclare()
        self.session.close()


def step_events(session: zenoh.Session, contract: Contract) -> tuple[Any, list[dict[str, Any]]]:
    seen: list[dict[str, Any]] = []
    subscriber = session.declare_subscriber(
        keys.events(ROBOT),
        lambda s: seen.append(contract.decode("run_event", s.payload.to_bytes())),
    )
    return subscriber, seen


@pytest.mark.parametrize(
    "lie", [zeros, minus_inf, plus_inf, locked_pose, keep_the_pose], ids=lambda f: f.__name__
)
def test_a_lying_worker_is_caught_and_changes_nothing(
    stack: Stack, patient_planner: Planner, lie: Lie
) -> None:
    """The patient planner takes every reply, however loaded the machine: a rogue's share is
    never scored here instead for being late. A lie that only the random spot check can see
    (one candidate a step, in the rogue's share or not) ranks the rogue's candidates until
    it is caught: it is given up to three runs to be caught, every command is still made
    from the planner's own J* of the pose chosen (finite costs), and the run after the
    catch is the in-process one."""
    planner = patient_planner
    rogue = Rogue(
        stack.endpoint, keys.worker_evaluate("rogue"), lie, keys.worker_token("rogue"),
        truthful=lie in (keep_the_pose, locked_pose),
    )  # fmt: skip
    subscriber, events = step_events(planner.session, planner.contract)
    results: list[TrialOutcome] = []
    try:
        assert planner.pool.wait_for(3, 30.0), "the rogue did not join"
        spot_only = lie in (plus_inf, keep_the_pose)
        while len(results) < (3 if spot_only else 1) and not planner.pool.stats["rogue"].faulty:
            results.append(planner.run(robot=ROBOT, **SPEC))
        if spot_only and planner.pool.stats["rogue"].faulty:
            results.append(planner.run(robot=ROBOT, **SPEC))  # the rogue excluded
        # every run's events, the last step's faults included, reach the subscriber
        assert wait_until(lambda: sum(e["kind"] == "finished" for e in events) == len(results))
    finally:
        subscriber.undeclare()
        rogue.close()
    expected = in_process_cost(SPEC)
    print(f"{lie.__name__}: {len(results)} runs, asked {rogue.asked} times")
    assert rogue.asked >= 1
    assert all(np.isfinite(result.cost_total) for result in results)
    for result in results[-1:] if spot_only else results:
        assert abs(result.cost_total - expected) <= 1e-9 * expected
    stats = planner.pool.stats["rogue"]
    assert all(not planner.pool.stats[w].faulty for w in planner.pool.live() if w != "rogue")
    if lie is minus_inf:  # its probe's answer is refused: never pinned, never asked
        assert stats.served == 0
        assert not stats.replier
        assert "rogue" not in planner.pool.usable()
        return
    assert stats.faulty
    assert stats.faults >= 1
    faults = [e["faults"] for e in events if e["kind"] == "step" and "faults" in e]
    assert faults
    assert set().union(*faults) == {"rogue"}
    assert "rogue" not in planner.pool.usable()


def test_late_replies_are_counted_late_not_as_impostors(stack: Stack) -> None:
    """A truthful worker that answers every share 0.3 s late (its probe in time), beyond a
    step's deadline: its shares are late, its own replies after the deadline are no
    impostor's, and the run's numbers are the in-process ones."""
    slow = Rogue(
        stack.endpoint, keys.worker_evaluate("slow"), lambda c: c, keys.worker_token("slow"),
        truthful=True, delay_s=0.3,
    )  # fmt: skip
    planner = Planner(stack.endpoint)
    try:
        assert wait_until(lambda: "slow" in planner.pool.usable(), 30.0)
        result = planner.run(robot=ROBOT, **{**SPEC, "n_points": 20})
    finally:
        planner.close()
        slow.close()
    stats = planner.pool.stats["slow"]
    print(f"slow: asked {slow.asked}, late {stats.fallbacks}, impostors {planner.pool.impostors}")
    assert stats.fallbacks >= 1
    assert planner.pool.impostors == 0
    assert not stats.faulty
    expected = in_process_cost({**SPEC, "n_points": 20})
    assert abs(result.cost_total - expected) <= 1e-9 * expected


def test_a_token_that_is_no_worker_id_is_ignored(stack: Stack, planner: Planner) -> None:
    """Tokens under ``cotransport/workers/`` whose last chunk is not a worker id (too long,
    or characters outside ``[A-Za-z0-9_-]``) are counted and never probed or shown."""
    bad = ["a.b", "x" * 65, "caf\u00e9", "sp ace"]
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        tokens = [session.liveliness().declare_token(keys.worker_token(b)) for b in bad]
        assert wait_until(lambda: planner.pool.tokens_refused >= len(bad), 30.0)
        for token in tokens:
            token.undeclare()
    assert sorted(planner.pool.live()) == ["w0", "w1"]
    assert not set(bad) & set(planner.pool.stats)


def test_a_queryable_without_a_token_is_never_taken(stack: Stack, planner: Planner) -> None:
    """A session that answers on every worker's key (``cotransport/evaluate/**``) but holds no
    liveliness token: asked with every request to a real worker, since its key matches;
    its replies come from another Zenoh session than the worker's and are ignored."""
    rogue = Rogue(stack.endpoint, f"{keys.PREFIX}/evaluate/**", zeros, token=None)
    try:
        time.sleep(0.5)  # its queryable reaches the router
        result = planner.run(robot=ROBOT, **SPEC)
    finally:
        rogue.close()
    expected = in_process_cost(SPEC)
    print(f"impostor: answered {rogue.asked} requests, {planner.pool.impostors} replies ignored")
    assert rogue.asked >= 10
    assert planner.pool.impostors >= 1  # those that came before the worker's (most do)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    assert planner.pool.live() == ["w0", "w1"]  # never shown as a worker
    assert not any(s.faulty for s in planner.pool.stats.values())  # nor blamed on one


def test_a_worker_whose_key_another_session_answers_is_asked_once_that_one_is_gone(
    stack: Stack, planner: Planner
) -> None:
    """An impostor already answering when a worker joins: the worker's probe gets valid
    replies from two sessions, so nobody can tell which is the worker's. It is not asked
    (no cost from either reaches a run, nobody is blamed) and is probed again until only
    one session answers: then it is pinned to that one and asked."""
    rogue = Rogue(stack.endpoint, keys.worker_evaluate("late"), zeros, token=None)
    late = Rogue(
        stack.endpoint, keys.worker_evaluate("late"), lambda c: c, keys.worker_token("late"),
        truthful=True,
    )  # fmt: skip
    try:
        assert wait_until(
            lambda: "late" in planner.pool.stats and planner.pool.stats["late"].probed.is_set()
        )
        assert "late" not in planner.pool.usable()
        result = planner.run(robot=ROBOT, **SPEC)
        asked_while_ambiguous = late.asked
        rogue.close()
        assert wait_until(lambda: "late" in planner.pool.usable(), 30.0)
        again = planner.run(robot=ROBOT, **SPEC)
    finally:
        late.close()
    expected = in_process_cost(SPEC)
    for outcome in (result, again):
        assert abs(outcome.cost_total - expected) <= 1e-9 * expected
    assert not planner.pool.stats["late"].faulty
    assert late.asked > asked_while_ambiguous  # asked once pinned
    print(f"probes while two sessions answered: {asked_while_ambiguous}; asked in all {late.asked}")


def test_an_impostor_that_spoils_the_probe_is_not_pinned(stack: Stack, planner: Planner) -> None:
    """An impostor on the key answers the worker's probe with another request's id and the
    real requests first, with zeros: the probe pins the worker's own session (the only
    valid answer), and the impostor's replies are ignored and counted."""
    rogue = Rogue(stack.endpoint, keys.worker_evaluate("late"), zeros, token=None, spoil_first=True)
    late = Rogue(
        stack.endpoint, keys.worker_evaluate("late"), lambda c: c, keys.worker_token("late"),
        truthful=True,
    )  # fmt: skip
    try:
        assert wait_until(lambda: "late" in planner.pool.usable())
        result = planner.run(robot=ROBOT, **SPEC)
    finally:
        late.close()
        rogue.close()
    expected = in_process_cost(SPEC)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    assert not planner.pool.stats["late"].faulty
    assert late.asked >= 2
    assert planner.pool.impostors >= 1


class Peak(threading.Thread):
    """The largest value ``of()`` took while it watched (every 5 ms)."""

    def __init__(self, of: Callable[[], int]) -> None:
        super().__init__(daemon=True)
        self.of = of
        self.peak = of()
        self.done = threading.Event()
        self.start()

    def run(self) -> None:
        while not self.done.wait(0.005):
            self.peak = max(self.peak, self.of())

    def stop(self) -> int:
        self.done.set()
        self.join()
        return self.peak


def test_phantom_worker_tokens_are_bounded(stack: Stack, planner: Planner) -> None:
    """Whoever may declare ``workers/*`` tokens declares 2,000 with nothing behind them,
    then churns 6,000 more: the pool keeps MAX_LIVE of them, probes PROBES_AT_ONCE at a time
    (no thread per token), keeps what it knows of the MAX_LIVE that left last only, and a
    worker that joins meanwhile is still found; the run's C_total is the in-process one."""
    pool = planner.pool
    baseline = threading.active_count()
    threads, live = Peak(threading.active_count), Peak(lambda: len(pool.live()))
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as phantoms:
        liveliness = phantoms.liveliness()
        tokens = [liveliness.declare_token(keys.worker_token(f"phantom{i}")) for i in range(2000)]
        assert wait_until(lambda: len(pool.live()) >= MAX_LIVE, 60.0)
        late = "late0"
        stack.start("late", "cotransport.services.pose_worker", "--id", late)
        assert wait_until(lambda: late in pool.usable(), 60.0), pool.live()[:5]
        result = planner.run(robot=ROBOT, **SPEC)
        for round_ in range(3):  # churn: tokens that come and go
            for token in tokens:
                token.undeclare()
            assert wait_until(lambda: len(pool.live()) == 3, 60.0), len(pool.live())
            tokens = [
                liveliness.declare_token(keys.worker_token(f"churn{round_}-{i}"))
                for i in range(2000)
            ]
            assert wait_until(lambda: len(pool.live()) >= MAX_LIVE, 60.0)
        most_threads, most_live = threads.stop(), live.stop()
        for token in tokens:
            token.undeclare()
        assert wait_until(lambda: len(pool.live()) == 3, 60.0)
    print(
        f"live tokens at most {most_live}; threads {baseline} -> at most {most_threads}; "
        f"{len(pool.stats)} workers' stats kept"
    )
    expected = in_process_cost(SPEC)
    assert abs(result.cost_total - expected) <= 1e-9 * expected
    assert most_threads <= baseline + PROBES_AT_ONCE + 3  # + the samplers, + Zenoh's own
    assert most_live == MAX_LIVE
    # the live workers, and what is known of the MAX_LIVE tokens that went last
    assert {"w0", "w1", late} <= set(pool.stats)
    assert len(pool.stats) <= 3 + MAX_LIVE
    assert pool.tokens_refused > 0
