"""Runs and experiments over real HTTP: submit, follow, cancel, results, artifacts, workers."""

from __future__ import annotations

import csv
import io
import math
import queue
import threading
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from cotransport.apps.stack import Stack
from cotransport.runtime import zenoh_config
from cotransport.wire import keys
from cotransport.wire.messages import Contract
from stack.helpers import in_process_cost, in_process_totals

from .helpers import SHORT, ApiServer

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def trial_spec(config: dict[str, object], algorithm: str, trial: int) -> dict[str, object]:
    """The RunSpec fields of one trial of an API configuration (for the in-process engine)."""
    return {
        "trajectory": config.get("trajectory", "A"),
        "variant": algorithm,
        "q": config.get("q", 0.4),
        "trial": trial,
        "seed": config.get("seed", 0),
        "n_points": config["n_points"],
    }


def test_experiment_through_the_stack(api: ApiServer) -> None:
    algorithms = ["PO-HU", "NPO-HU"]
    config = {"trajectory": "B", "algorithms": algorithms, "trials": 2, "q": 0.7,
              "seed": 3, "n_points": SHORT}  # fmt: skip
    response = api.client.post("/runs", json=config)
    assert response.status_code == 202
    run_id = response.json()["id"]
    assert response.headers["location"] == f"/runs/{run_id}"
    assert response.json()["state"] in ("queued", "running")

    run = api.wait(run_id)
    assert run["state"] == "finished", run
    assert run["progress"]["steps_done"] == run["progress"]["steps_total"] == 4 * (SHORT - 1)
    assert run["progress"]["trials_done"] == 4
    assert run["started_at"] <= run["finished_at"]

    # every trial is the in-process engine's trial (same seed, same draws)
    by_algorithm = {r["algorithm"]: r for r in run["results"]}
    for trial in run["trials"]:
        expected = in_process_totals(trial_spec(config, trial["algorithm"], trial["trial"]))
        assert trial["cost_total"] == pytest.approx(expected["cost_total"], rel=1e-9)
        for failure in ("ee_error_max", "saturated_fraction"):  # as in process
            assert trial[failure] == pytest.approx(expected[failure], rel=1e-9, abs=1e-12)
        parts = trial["tracking"] + trial["input"] + trial["pose"]
        assert parts == pytest.approx(trial["cost_total"], rel=1e-12)
        assert trial["steps"] == SHORT - 1
    for algorithm in algorithms:
        costs = [t["cost_total"] for t in run["trials"] if t["algorithm"] == algorithm]
        result = by_algorithm[algorithm]
        assert result["n"] == 2
        assert result["cost_total"] == costs
        assert result["mean"] == pytest.approx(sum(costs) / 2)
        std = abs(costs[0] - costs[1]) / math.sqrt(2)  # sample std of two values
        assert result["std"] == pytest.approx(std)
        assert result["ci95"] == pytest.approx(1.96 * std / math.sqrt(2))
        assert (result["median"], result["max"]) == pytest.approx((sum(costs) / 2, max(costs)))
        errors = [t["ee_error_max"] for t in run["trials"] if t["algorithm"] == algorithm]
        for share, limit_m in (("over_10cm", 0.1), ("over_20cm", 0.2)):
            assert result[share] == sum(e > limit_m for e in errors) / 2
        shares = [t["saturated_fraction"] for t in run["trials"] if t["algorithm"] == algorithm]
        assert result["saturated_fraction"] == pytest.approx(sum(shares) / 2)  # equal steps

    listed = api.client.get("/runs").json()
    assert run_id in [r["id"] for r in listed["runs"]]
    assert listed["count"] == len(listed["runs"])
    finished = api.client.get("/runs", params={"state": "finished"}).json()["runs"]
    assert all(r["state"] == "finished" for r in finished)

    names = {a["name"]: a for a in api.client.get(f"/runs/{run_id}/artifacts").json()["artifacts"]}
    assert set(names) == {"results.csv", "trials.csv", "steps.csv", "paths.png", "cost.png"}
    table = api.client.get(names["results.csv"]["url"])
    assert table.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(table.text)))
    assert [r["algorithm"] for r in rows] == algorithms
    for row in rows:
        assert float(row["mean"]) == pytest.approx(by_algorithm[row["algorithm"]]["mean"])
        assert float(row["over_20cm"]) == by_algorithm[row["algorithm"]]["over_20cm"]
        assert int(row["n"]) == 2
    for name in ("paths.png", "cost.png"):
        image = api.client.get(names[name]["url"])
        assert image.headers["content-type"] == "image/png"
        assert image.content.startswith(PNG_MAGIC)
        assert len(image.content) == names[name]["size_bytes"]

    # the accumulated cost of steps.csv, recomputed from the published states, ends at C_total
    steps = list(csv.DictReader(io.StringIO(api.client.get(names["steps.csv"]["url"]).text)))
    assert len(steps) == 4 * SHORT
    for trial in run["trials"]:
        key = (trial["algorithm"], str(trial["trial"]))
        mine = [s for s in steps if (s["algorithm"], s["trial"]) == key]
        assert [int(s["step"]) for s in mine] == list(range(SHORT))
        assert float(mine[-1]["accumulated_cost"]) == pytest.approx(trial["cost_total"], rel=1e-9)
        misses = sum(s["deadline_met"] == "False" for s in mine[1:])
        assert misses == trial["deadline_misses"]  # the per-step records add up


def test_full_matrices_are_the_scaled_ones(api: ApiServer) -> None:
    """Q = 1000·I₆ written out, R = I₉, Σ of q = 0.4 written out: the same C_total."""
    sigma = (0.4 * np.diag([0.015**2, 0.025**2, 0.015**2])).tolist()
    common = {"algorithms": ["PO-HU"], "n_points": SHORT, "seed": 5}
    scaled = api.submit(**common)
    full = api.submit(**common, Q=(1000 * np.eye(6)).tolist(), R=np.eye(9).tolist(), Sigma=sigma)
    a, b = api.wait(scaled), api.wait(full)
    assert a["state"] == b["state"] == "finished"
    assert a["trials"][0]["cost_total"] == pytest.approx(b["trials"][0]["cost_total"], rel=1e-12)
    assert b["config"]["Q"][0][0] == 1000


def test_progress_as_server_sent_events(api: ApiServer) -> None:
    run_id = api.submit(algorithms=["PO-HU", "PO-NHU"], n_points=SHORT)
    events = list(api.events(run_id))
    kinds = [kind for kind, _ in events]
    assert kinds[-1] == "end"
    assert kinds.count("end") == 1
    progress = [data for kind, data in events if kind == "progress"]
    assert progress, "no progress event before the end"
    done = [p["steps_done"] for p in progress]
    assert done == sorted(done)  # never goes back
    assert all(p["steps_total"] == 2 * (SHORT - 1) for p in progress)
    end = events[-1][1]
    assert end["id"] == run_id
    assert end["state"] == "finished"
    assert end["progress"]["steps_done"] == 2 * (SHORT - 1)
    # a finished run's stream is its end event at once
    assert [kind for kind, _ in api.events(run_id)] == ["end"]


def test_cancel_running_and_queued(api: ApiServer) -> None:
    long_run = api.submit(algorithms=["PO-HU"], trials=3, clock="realtime")  # 150 s if let run
    queued = api.submit(algorithms=["NPO-HU"], n_points=SHORT)
    api.wait(long_run, lambda r: r["state"] == "running" and r["progress"]["steps_done"] > 2)
    assert api.run(queued)["state"] == "queued"

    response = api.client.post(f"/runs/{queued}/cancel")
    assert response.status_code == 202
    assert response.json()["state"] == "cancelled"  # a queued run is cancelled at once

    response = api.client.post(f"/runs/{long_run}/cancel")
    assert response.status_code == 202
    run = api.wait(long_run, timeout_s=30.0)
    assert run["state"] == "cancelled"
    assert 0 < run["progress"]["steps_done"] < run["progress"]["steps_total"]
    assert run["trials"] == []

    for run_id in (long_run, queued):
        response = api.client.post(f"/runs/{run_id}/cancel")
        assert response.status_code == 409
        assert "cancelled" in response.json()["detail"]


def test_cancel_a_finished_run_is_a_conflict(api: ApiServer) -> None:
    run_id = api.submit(algorithms=["NPO-HU"], n_points=SHORT)
    assert api.wait(run_id)["state"] == "finished"
    response = api.client.post(f"/runs/{run_id}/cancel")
    assert response.status_code == 409
    assert "finished" in response.json()["detail"]
    assert api.run(run_id)["state"] == "finished"


def test_workers_and_health(api: ApiServer) -> None:
    workers = api.client.get("/workers").json()
    assert workers["count"] == 2
    assert sorted(w["id"] for w in workers["workers"]) == ["w0", "w1"]
    assert workers["deadline_ms"] == pytest.approx(30.0)
    health = api.client.get("/healthz").json()
    assert health["status"] == "ok"


def test_a_runs_record_counts_the_frames_it_refused(api: ApiServer, stack: Stack) -> None:
    """Another session puts an unsigned state for the next step after each of the run's:
    the run goes on with the same numbers, and ``GET /runs/{id}`` counts what its planner
    refused, by kind and why."""
    contract, sent = Contract(), list[int]()
    seen: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
    zeros = [("base_xy", 2), ("theta", 8), ("ee_pose", 6), ("u_executed", 9)]

    def forge(session: zenoh.Session) -> None:
        publisher = session.declare_publisher(keys.state("fetch0"))
        while (head := seen.get()) is not None:
            if len(sent) < 20 and head["stamp_us"] != 1:  # not one of its own
                fake = {**head, "step": head["step"] + 1, "stamp_us": 1}
                arrays = [(name, np.zeros((head["lanes"], width))) for name, width in zeros]
                publisher.put(contract.encode_frame("robot_state", fake, arrays))
                sent.append(fake["step"])
        publisher.undeclare()

    with zenoh.open(zenoh_config.config("client", [stack.endpoint])) as session:
        forger = threading.Thread(target=forge, args=(session,))
        forger.start()
        subscriber = session.declare_subscriber(
            keys.state("fetch0"),
            lambda s: seen.put(contract.decode_frame("robot_state", s.payload.to_bytes()).header),
        )
        time.sleep(0.5)  # its subscription reaches the router
        config = {"algorithms": ["PO-HU"], "trials": 1, "n_points": SHORT}
        run = api.wait(api.submit(**config))
        subscriber.undeclare()
        seen.put(None)
        forger.join(10)
    assert run["state"] == "finished", run["error"]
    assert len(sent) == 20
    print(f"refused: {run['rejected']}")
    assert 1 <= run["rejected"]["robot_state"]["not signed"] <= len(sent)
    expected = in_process_cost(trial_spec(config, "PO-HU", 0))
    assert run["trials"][0]["cost_total"] == pytest.approx(expected, rel=1e-9)
