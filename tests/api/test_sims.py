"""Simulators scale out: replicas own their robot namespaces, an experiment's batches spread
over every live simulator, and one killed mid-experiment loses nothing but its batches in
flight, run again elsewhere with the same numbers."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from cotransport.apps.hosts import cpu_group
from cotransport.apps.stack import Stack, local_stack
from cotransport.runtime import zenoh_config
from cotransport.spec import RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract
from stack.helpers import wait_until

from .helpers import ApiServer
from .test_experiments import in_process_table, same_rows, submit, wait

SIMS = ["s0", "s1", "sim"]  # two replicas beside the default simulator
#: Eight cells, a batch each (2 algorithms × 4 trials): the six slots (two per simulator)
#: take six of them at once.
ENV = {
    "COTRANSPORT_LANES_PER_BATCH": "4",
    "COTRANSPORT_BATCHES_IN_FLIGHT": "2",
    "COTRANSPORT_MAX_QUEUED_STEPS": "2000000",
}
GRID: dict[str, Any] = {
    "grid": {"trajectory": ["A", "B"], "reference": ["nominal"], "Q": [500, 1000], "q": [0.4, 0.7]},
    "run": {"algorithms": ["PO-HU", "NPO-HU"], "trials": 4, "seed": 5, "n_points": 40},
}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """The default simulator and replicas s0 and s1; s1 on a twentieth of a core (a CPU
    quota), so that a batch of its lasts seconds whatever the machine's speed."""
    logs = tmp_path_factory.mktemp("sims") / "logs"
    with cpu_group(0.05) as small, local_stack(logs, workers=2, sims=1) as running:
        running.start("sim-s1", "cotransport.services.sim", "--id", "s1", prefix=small)
        running.wait_ready()
        yield running
        running.stop()  # before the group goes


@pytest.fixture
def api(stack: Stack, tmp_path: Path) -> Iterator[ApiServer]:
    server = ApiServer(stack.endpoint, tmp_path / "data", tmp_path / "api.log", env=ENV)
    server.wait_ready(workers=2)
    assert wait_until(lambda: server.client.get("/sims").json()["count"] == len(SIMS), 30.0)
    yield server
    server.stop()


def setup_replies(stack: Stack, robot: str) -> list[dict[str, Any]]:
    """Every answer to one valid setup of ``robot``."""
    contract = Contract()
    spec = RunSpec(n_points=20).model_dump(mode="json")
    message = {"robot": robot, "run_id": f"probe-{robot}", "trials": [0], "spec": spec}
    payload = contract.encode("run_setup", message)
    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        replies = session.get(
            keys.robot_setup(robot), payload=payload, timeout=10.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        )  # fmt: skip
        return [contract.decode("setup_reply", r.ok.payload.to_bytes()) for r in replies if r.ok]


def test_each_namespace_has_one_simulator(stack: Stack, api: ApiServer) -> None:
    """A replica answers its own namespaces alone; the default simulator every other one,
    and never a replica's."""
    assert [s["id"] for s in api.client.get("/sims").json()["sims"]] == SIMS
    for robot, service in (("s0-x7", "sim s0"), ("s1-probe", "sim s1"), ("lone0", "sim")):
        answers = setup_replies(stack, robot)
        assert [(a["service"], a["ok"]) for a in answers] == [(service, True)], robot


def test_an_experiment_spreads_over_every_simulator(api: ApiServer, tmp_path: Path) -> None:
    run_id = submit(api, GRID)
    done = wait(api, run_id)
    assert done["state"] == "finished", done
    same_rows(done["table"], in_process_table(GRID, tmp_path / "inprocess"))
    sims = {s["id"]: s for s in api.client.get("/sims").json()["sims"]}
    assert sum(s["batches"] for s in sims.values()) == 8
    # the six slots took the first six batches at once: every simulator ran two or more
    assert all(s["batches"] >= 2 and s["rate"] > 0 for s in sims.values()), sims


def test_a_simulator_killed_mid_experiment_loses_nothing(
    stack: Stack, api: ApiServer, tmp_path: Path
) -> None:
    """s1 is killed while it runs two batches (300 points on a twentieth of a core: seconds
    each, so that the kill falls inside them): they run again on the others, and the table
    is the same."""
    body = {**GRID, "run": {**GRID["run"], "n_points": 300}}
    run_id = submit(api, body)

    def s1_busy() -> bool:
        sims = {s["id"]: s for s in api.client.get("/sims").json()["sims"]}
        return sims["s1"]["in_flight"] == 2

    assert wait_until(s1_busy, 60.0)
    stack.kill("sim-s1", signal.SIGKILL)
    done = wait(api, run_id)
    assert done["state"] == "finished", done
    same_rows(done["table"], in_process_table(body, tmp_path / "inprocess"))
    assert "s1" not in [s["id"] for s in api.client.get("/sims").json()["sims"]]
    log = api.log_path.read_text()
    assert log.count("simulator s1 left during a batch") == 2  # both of its batches
