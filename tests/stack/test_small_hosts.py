"""Small hosts are used, not dropped: two pose workers held to a twentieth of a core each (a
cgroup CPU quota apiece, and no other worker), through a lockstep batch of 60 lanes."""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator

import pytest

from cotransport.apps.hosts import cpu_group
from cotransport.apps.stack import Stack, local_stack
from cotransport.numerics.planning import LOCAL, Variant
from cotransport.runtime.remote import Lane, run_batch
from cotransport.spec import RunSpec

from .helpers import KIN, Planner, in_process_cost

LANES, POINTS = 60, 40
SMALL = ("small0", "small1")


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    logs = tmp_path_factory.mktemp("small") / "logs"
    with contextlib.ExitStack() as hosts, local_stack(logs, workers=0) as running:
        for worker in SMALL:
            quota = hosts.enter_context(cpu_group(0.05))
            running.start(worker, "cotransport.services.pose_worker", "--id", worker,
                          prefix=quota)  # fmt: skip
        running.wait_ready()
        yield running
        running.stop()  # before the groups go


def test_small_workers_get_shares_they_answer_in_time(stack: Stack) -> None:
    planner = Planner(stack.endpoint)
    try:
        assert planner.pool.wait_for(2, 60.0)
        spec = RunSpec(algorithms=["PO-HU"], trials=LANES, n_points=POINTS)
        lanes = [Lane(Variant.PO_HU, k) for k in range(LANES)]
        result = run_batch(
            planner.session, planner.contract, spec, lanes, "small", uuid.uuid4().hex,
            planner.pool.lockstep, KIN, message_timeout_s=60.0,
        )  # fmt: skip
    finally:
        planner.close()
    for trial in (0, LANES - 1):
        expected = in_process_cost({"n_points": POINTS, "trial": trial})
        assert abs(result.cost_total[trial] - expected) <= 1e-9 * expected
    steps = len(result.sources)
    for worker in SMALL:
        stats = planner.pool.stats[worker]
        took_part = sum(worker in step for step in result.sources)
        print(
            f"{worker}: in {took_part} of {steps} steps, {stats.fallbacks} late; "
            f"{stats.rate:.3g} candidate-steps/s, latency {stats.latency_s * 1e3:.1f} ms"
        )
        # used (in as many steps as it paid for its round trip: the pool's choice), never
        # left out, and late at most for a share sized before its rate was known
        assert took_part >= 0.25 * steps
        assert stats.benched_until == 0.0
        assert stats.fallbacks <= 2
    # the planner scored what a worker was late for, at most the first shares' (sized
    # before the workers' rates were known)
    local = sum(LOCAL in step for step in result.sources)
    print(f"steps with a share scored in the planner: {local}")
    assert local <= 2
