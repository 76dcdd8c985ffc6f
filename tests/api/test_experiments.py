"""Experiments over REST: a grid through the services, the Table I engine's numbers and
files, bad input, a full queue, cancel, and a resume after the API was killed."""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from cotransport.apps.experiments import Sweep, run_sweep, summarize
from cotransport.apps.stack import Stack, local_stack
from cotransport.services.planner.models import ExperimentCreate
from cotransport.services.planner.store import RunStore
from cotransport.spec import MAX_GRID_CELLS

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


def test_a_grid_beyond_the_cell_limit_is_refused_before_any_work(api: ApiServer) -> None:
    """300 Q × 300 q (a 5.5 KB body) is refused at once, naming the limit, not built."""
    grid = {"Q": [float(c) for c in range(1, 301)], "q": [c / 100 for c in range(300)]}
    response = api.client.post("/experiments", json={"grid": grid})
    assert response.status_code == 422, response.text
    (error,) = response.json()["detail"]
    assert error["loc"] == ["body", "grid"]
    assert "360000 cells" in error["msg"]
    assert f"at most {MAX_GRID_CELLS}" in error["msg"]
    repeated = api.client.post("/experiments", json={"grid": {"Q": [1000, 1000.0]}})
    assert repeated.status_code == 422
    assert repeated.json()["detail"][0]["loc"] == ["body", "grid", "Q"]
    assert api.client.get("/experiments").json()["count"] == 0


def test_a_large_grid_is_built_off_the_event_loop(api: ApiServer) -> None:
    """A grid at the cell limit over a path of 3,000 points takes a while to validate (every
    cell is checked as a run): /healthz answers, again and again, while it is. (The body is
    encoded and the client made first, so that the request reaches the API at once.)"""
    path = [[0.001 * i, 0.0, 0.0, 0.0, 0.0, 0.0] for i in range(3000)]
    grid = {"trajectory": None, "reference": ["nominal", "predicted"],
            "Q": [float(c) for c in range(1, 17)], "q": [c / 10 for c in range(8)]}  # fmt: skip
    body = json.dumps({"grid": grid, "run": {"path": path}}).encode()
    answered = threading.Event()
    outcome: dict[str, Any] = {}
    with httpx.Client(base_url=api.base_url, timeout=120.0) as client:
        assert client.get("/healthz").status_code == 200  # connected

        def post() -> None:
            headers = {"content-type": "application/json"}
            outcome["response"] = client.post("/experiments", content=body, headers=headers)
            answered.set()

        poster = threading.Thread(target=post)
        poster.start()
        health = 0
        while not answered.is_set() and health < 3:
            response = api.client.get("/healthz", timeout=120.0)
            assert response.status_code == 200
            health += not answered.is_set()
        poster.join(120)
    assert health == 3, "the event loop was held while the grid was made"
    # validated whole (256 cells), then too many trial-steps for the queue
    assert outcome["response"].status_code == 429, outcome["response"].text


def test_cells_apart_by_less_than_a_printed_digit_are_two_cells(api: ApiServer) -> None:
    """q = 0.4 and 0.4000001 are two cells, each with its own unit files and rows."""
    body = {
        "grid": {"trajectory": ["A"], "reference": ["nominal"], "Q": [1000], "q": [0.4, 0.4000001]},
        "run": {"algorithms": ["PO-HU"], "trials": 2, "seed": 3, "n_points": 20},
    }
    done = wait(api, submit(api, body))
    assert done["state"] == "finished", done
    assert done["units"] == {"done": 2, "total": 2}
    assert [row["q"] for row in done["table"] if row["accounting"] == "paper"] == [0.4, 0.4000001]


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


def test_a_resubmission_reuses_the_units_a_cancel_kept(api: ApiServer) -> None:
    """Cancelled with some units written, the same experiment submitted again computes only
    the others; one of another seed reuses none."""
    body = {**SMALL, "run": {**SMALL["run"], "n_points": 300}}
    first = submit(api, body)
    wait(api, first, until=lambda b: b["units"]["done"] >= 2)
    api.client.post(f"/experiments/{first}/cancel")
    kept = wait(api, first, timeout_s=60)["units"]["done"]
    assert 2 <= kept < 8
    again = submit(api, body)
    done = wait(api, again)
    assert done["state"] == "finished", done
    log = api.log_path.read_text()
    assert f"experiment {again}: {kept} units kept from earlier submissions" in log
    assert f"4 batches of at most 4 lanes, {4 - kept // 2} to run" in log
    other = submit(api, {**body, "run": {**body["run"], "seed": 4, "n_points": 20}})
    assert wait(api, other)["state"] == "finished"
    assert f"experiment {other}: 4 batches of at most 4 lanes, 4 to run" in api.log_path.read_text()


def test_cut_unit_files_and_leftovers_are_computed_again(stack: Stack, tmp_path: Path) -> None:
    """After a kill -9: a unit file cut short (a disk that lost its tail), a writer's leftover
    of this release (``.npz.tmp``) and of an older one (``.npz.tmp.npz``) are not taken for
    results: the resumed experiment removes them, computes the cut unit again and finishes
    with the in-process engine's table."""
    data = tmp_path / "data"
    body = {**SMALL, "run": {**SMALL["run"], "n_points": 300}}
    first = server(stack, data, "first")
    run_id = submit(first, body)
    wait(first, run_id, until=lambda b: b["units"]["done"] >= 1)
    assert first.stop(signal.SIGKILL) == -signal.SIGKILL
    units = data / "runs" / run_id / "units"
    cut = sorted(units.glob("*.npz"))[0]
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    (units / "A_N_Q1000_q0.7_NPO-HU_0000-0004.npz.tmp.npz").write_bytes(b"PK\x03\x04 half")
    (units / "B_N_Q1000_q0.4_PO-HU_0000-0004.npz.tmp").write_bytes(b"PK\x03\x04 half")
    second = server(stack, data, "second")
    try:
        done = wait(second, run_id)
        assert done["state"] == "finished", done
        assert done["units"] == {"done": 8, "total": 8}
        assert sorted(p.name for p in units.iterdir() if not p.name.endswith(".npz")) == []
        assert f"{cut} is unreadable" in (data.parent / "second.log").read_text()
        same_rows(done["table"], in_process_table(body, tmp_path / "inprocess"))
    finally:
        second.stop()


def test_a_sim_that_dies_fails_the_experiment_with_the_reason(tmp_path: Path) -> None:
    """A sim killed mid-experiment is a failure that says what was missing, not a cancel."""
    with local_stack(tmp_path / "logs", workers=1) as own:
        api = ApiServer(own.endpoint, tmp_path / "data", tmp_path / "api.log", env=ENV)
        try:
            api.wait_ready(workers=1)
            run_id = submit(api, {**SMALL, "run": {**SMALL["run"], "n_points": 300}})
            wait(api, run_id, until=lambda b: b["progress"]["steps_done"] > 0)
            own.kill("sim")
            done = wait(api, run_id)
            assert done["state"] == "failed", done
            # within a batch the state is what went missing; between two, the simulator
            missing = ("no state message for step", "no simulator (cotransport/sims/*)")
            assert any(reason in done["error"] for reason in missing), done["error"]
        finally:
            api.stop()


def test_an_experiment_kept_by_an_earlier_release_still_reads(stack: Stack, tmp_path: Path) -> None:
    """A grid kept before each value had to be listed once (Q = [1000, 1000]) is listed
    and shown as it was, not refused on every read."""
    data = tmp_path / "data"
    kept = ExperimentCreate.model_validate(SMALL).model_dump(mode="json")
    kept["grid"]["Q"] = [1000.0, 1000.0]
    store = RunStore(data / "runs.sqlite3")
    store._db.execute(
        "INSERT INTO runs (id, seq, kind, state, robot, config, created_ns) "
        "VALUES ('kept', 1, 'experiment', 'cancelled', ?, ?, 1)",
        (ROBOT, json.dumps(kept)),
    )
    store.close()
    api = server(stack, data, "api")
    try:
        listed = api.client.get("/experiments")
        assert listed.status_code == 200, listed.text
        assert [e["id"] for e in listed.json()["experiments"]] == ["kept"]
        shown = api.client.get("/experiments/kept").json()
        assert shown["config"]["grid"]["Q"] == [1000.0, 1000.0]
        assert shown["units"]["total"] == 16  # 8 cells as counted then x 2 algorithms
    finally:
        api.stop()
