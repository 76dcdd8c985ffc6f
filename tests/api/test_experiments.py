"""Experiments over REST: a grid through the services, the Table I engine's numbers and
files, bad input, a full queue, cancel, and a resume after the API was killed."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cotransport.apps.experiments import Sweep, run_sweep, summarize
from cotransport.apps.stack import Stack
from cotransport.services.planner.models import ExperimentCreate

from .helpers import ApiServer

ROBOT = "exp0"
#: Small batches so that an experiment has several, two in flight.
ENV = {
    "COTRANSPORT_SIM_ROBOT": ROBOT,
    "COTRANSPORT_LANES_PER_BATCH": "4",
    "COTRANSPORT_BATCHES_IN_FLIGHT": "2",
    "COTRANSPORT_MAX_QUEUED_STEPS": "2000000",
}
#: Four cells (A, B × q = 0.4, 0.7, nominal, Q = 1000), two algorithms, 4 trials, 40
#: points: four batches (a cell's lanes are a batch here), two at a time.
SMALL: dict[str, Any] = {
    "grid": {"trajectory": ["A", "B"], "reference": ["nominal"], "Q": [1000], "q": [0.4, 0.7]},
    "run": {"algorithms": ["PO-HU", "NPO-HU"], "trials": 4, "seed": 3, "n_points": 40},
}


def server(stack: Stack, data: Path, name: str) -> ApiServer:
    api = ApiServer(stack.endpoint, data, data.parent / f"{name}.log", env=ENV)
    api.wait_ready(workers=2)
    return api


@pytest.fixture
def api(stack: Stack, tmp_path: Path) -> Iterator[ApiServer]:
    running = server(stack, tmp_path / "data", "api")
    yield running
    running.stop()


def submit(api: ApiServer, body: dict[str, Any]) -> str:
    response = api.client.post("/experiments", json=body)
    assert response.status_code == 202, response.text
    assert response.headers["location"] == f"/experiments/{response.json()['id']}"
    run_id: str = response.json()["id"]
    return run_id


def wait(api: ApiServer, run_id: str, timeout_s: float = 300.0, until: Any = None) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        body = api.client.get(f"/experiments/{run_id}").json()
        if until(body) if until else body["state"] in ("finished", "failed", "cancelled"):
            return body
        time.sleep(0.1)
    raise TimeoutError(body)


def in_process_table(body: dict[str, Any], out: Path) -> list[dict[str, Any]]:
    """Table I's rows of the same experiment by ``cotransport table1``'s engine."""
    sweep = Sweep(ExperimentCreate.model_validate(body), chunk=25)
    return summarize(sweep, run_sweep(out, sweep, jobs=2, progress=lambda s: None))


def same_rows(got: list[dict[str, Any]], expected: list[dict[str, Any]]) -> None:
    assert [(r["traj"], r["algorithm"]) for r in got] == [
        (r["traj"], r["algorithm"]) for r in expected
    ]
    for mine, theirs in zip(got, expected, strict=True):
        for key in ("mean", "std", "ci95", "median", "p95", "max", "pose_cost",
                    "over_10cm", "over_20cm", "saturated_fraction"):  # fmt: skip
            assert mine[key] == pytest.approx(theirs[key], rel=1e-9, abs=1e-12), (mine, key)
        assert mine["n"] == theirs["n"]


def test_experiment_gives_the_table_of_the_in_process_engine(
    api: ApiServer, tmp_path: Path
) -> None:
    run_id = submit(api, SMALL)
    events = [kind for kind, _ in api.events_of(f"/experiments/{run_id}/events")]
    assert events[-1] == "end"
    assert "progress" in events
    done = wait(api, run_id)
    assert done["state"] == "finished", done
    assert done["progress"]["steps_done"] == done["progress"]["steps_total"] == 4 * 2 * 4 * 39
    assert done["units"] == {"done": 8, "total": 8}  # 4 cells x 2 algorithms x 1 chunk
    same_rows(done["table"], in_process_table(SMALL, tmp_path / "inprocess"))
    for name, media in (
        ("table1.csv", "text/csv"),
        ("table1.md", "text/markdown"),
        ("fig3_paths.png", "image/png"),
        ("fig4_accumulated_cost.png", "image/png"),
    ):
        response = api.client.get(f"/experiments/{run_id}/artifacts/{name}")
        assert response.status_code == 200, name
        assert response.headers["content-type"].startswith(media)
    table = api.client.get(f"/experiments/{run_id}/artifacts/table1.md").text
    assert "best (paper)" in table
    listed = api.client.get("/experiments").json()
    assert run_id in [e["id"] for e in listed["experiments"]]
    assert api.client.get(f"/runs/{run_id}").status_code == 404  # an experiment, not a run


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"grid": "table2"}, "grid"),
        ({"grid": {"trajectory": ["C"]}}, "trajectory"),
        ({"grid": {"q": [-1]}}, "q"),
        ({"run": {"trials": 0}}, "trials"),
        ({"run": {"algorithms": ["PO-HU", "XX"]}}, "algorithms"),
        ({"run": {"horizon": 50}, "grid": {"reference": ["predicted"]}}, "horizon"),
        ({"grid": "table1", "extra": 1}, "extra"),
    ],
)
def test_bad_input_is_named(api: ApiServer, body: dict[str, Any], field: str) -> None:
    response = api.client.post("/experiments", json=body)
    assert response.status_code == 422, response.text
    assert field in response.text


def test_a_grid_too_large_for_the_queue_is_refused(api: ApiServer) -> None:
    response = api.client.post("/experiments", json={"grid": "table1"})  # 3.2 M trial-steps
    assert response.status_code == 429
    assert "trial-steps" in response.json()["detail"]
    assert response.headers["retry-after"]


def test_cancel_stops_every_batch_and_keeps_finished_units(api: ApiServer) -> None:
    body = {**SMALL, "run": {**SMALL["run"], "n_points": 300}}
    run_id = submit(api, body)
    wait(api, run_id, until=lambda b: b["units"]["done"] >= 2)
    response = api.client.post(f"/experiments/{run_id}/cancel")
    assert response.status_code == 202
    done = wait(api, run_id, timeout_s=60)
    assert done["state"] == "cancelled"
    assert 2 <= done["units"]["done"] < done["units"]["total"]
    assert done["table"] == []
    assert api.client.post(f"/experiments/{run_id}/cancel").status_code == 409


def test_killed_api_resumes_the_experiment(stack: Stack, tmp_path: Path) -> None:
    data = tmp_path / "data"
    body = {**SMALL, "run": {**SMALL["run"], "n_points": 300}}
    first = server(stack, data, "first")
    run_id = submit(first, body)
    wait(first, run_id, until=lambda b: b["units"]["done"] >= 1)
    assert first.stop(signal.SIGKILL) == -signal.SIGKILL
    second = server(stack, data, "second")
    try:
        resumed = second.client.get(f"/experiments/{run_id}").json()
        assert resumed["state"] in ("queued", "running")
        kept = resumed["units"]["done"]
        assert kept >= 1
        done = wait(second, run_id)
        assert done["state"] == "finished", done
        same_rows(done["table"], in_process_table(body, tmp_path / "inprocess"))
        log = (data.parent / "second.log").read_text()
        assert f"4 batches of at most 4 lanes, {4 - kept // 2} to run" in log  # resumed
    finally:
        second.stop()
