"""Bad requests get 4xx naming what is wrong: 422 with the field, 404, 409; never a 5xx."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cotransport.services.planner.models import RunCreate

from .helpers import SHORT, ApiServer

ASYMMETRIC = np.eye(6).tolist()
ASYMMETRIC[0][1] = 1.0
INDEFINITE_SIGMA = np.diag([1.0, -1.0, 1.0]).tolist()
SINGULAR_R = np.diag([1.0] * 8 + [0.0]).tolist()


@pytest.mark.parametrize(
    ("config", "field", "words"),
    [
        ({"trajectory": "C"}, "trajectory", "'A', 'B', 'slalom' or 'meander'"),
        ({"reference": "lstm"}, "reference", "nominal"),
        ({"algorithms": []}, "algorithms", "at least 1"),
        ({"algorithms": ["PO-HU", "XPO"]}, "algorithms", "PO-NHU"),
        ({"algorithms": ["PO-HU", "PO-HU"]}, "algorithms", "twice"),
        ({"Q": -1}, "Q", "greater than or equal to 0"),
        ({"Q": ASYMMETRIC}, "Q", "symmetric"),
        ({"Q": [[1.0] * 6] * 5}, "Q", "at least 6"),
        ({"R": SINGULAR_R}, "R", "positive definite"),
        ({"Sigma": INDEFINITE_SIGMA}, "Sigma", "positive semi-definite"),
        ({"q": 11}, "q", "less than or equal to 10"),
        ({"sigma": "variance"}, "sigma", "std"),
        ({"horizon": 0}, "horizon", "greater than or equal to 1"),
        ({"horizon": 101}, "horizon", "less than or equal to 100"),
        ({"candidates": 0}, "candidates", "greater than or equal to 1"),
        ({"sampling": "grid"}, "sampling", "nullspace"),
        ({"radius": 2.0}, "radius", "less than or equal to 1"),
        ({"trials": 0}, "trials", "greater than or equal to 1"),
        ({"seed": -1}, "seed", "greater than or equal to 0"),
        ({"n_points": 1}, "n_points", "greater than or equal to 2"),
        ({"n_points": 501}, "n_points", "less than or equal to 500"),
        ({"backend": "gazebo"}, "backend", "mujoco"),
        ({"clock": "fast"}, "clock", "realtime"),
        ({"target": "robot"}, "target", "fetch"),
        ({"recording": "maybe"}, "recording", "boolean"),
        ({"horizon": "eight"}, "horizon", "integer"),
        # limits across fields: what a run would fail on later is refused now
        ({"reference": "predicted", "horizon": 50}, "horizon", "at most 10"),
        ({"path": [[0.0] * 6] * 3, "n_points": 5}, "n_points", "less than or equal to 3"),
        ({"path": [[0.0] * 7] * 3}, "path", "at most 6"),
        ({"speed": 2}, "speed", "Extra inputs are not permitted"),
        # the real robot: asked for explicitly, and on the wall clock
        ({"target": "fetch", "clock": "realtime"}, "confirm_real_robot", "real robot"),
        (
            {"target": "fetch", "clock": "realtime", "confirm_real_robot": False},
            "confirm_real_robot",
            "real robot",
        ),
        ({"target": "fetch", "confirm_real_robot": True}, "target", "realtime"),
        *(
            (
                {"target": "fetch", "clock": "realtime", "confirm_real_robot": loose},
                "confirm_real_robot",
                "valid boolean",
            )
            for loose in ("true", 1, "yes", 1.0)
        ),
    ],
)
def test_invalid_configuration_names_the_field(
    api: ApiServer, config: dict[str, Any], field: str, words: str
) -> None:
    before = api.client.get("/runs").json()["count"]
    response = api.client.post("/runs", json={"n_points": SHORT, **config})
    assert response.status_code == 422, response.text
    errors = response.json()["detail"]
    assert any(e["loc"][:2] == ["body", field] for e in errors), errors
    assert any(words in e["msg"] for e in errors if e["loc"][:2] == ["body", field]), errors
    assert api.client.get("/runs").json()["count"] == before  # nothing was queued


def test_a_run_larger_than_one_setup_holds_is_refused(api: ApiServer) -> None:
    """The sim runs a run's lanes in one batch: 4 algorithms × 1000 trials × 600 points is
    more than a setup may ask of it, refused now rather than at setup."""
    path = [[0.001 * i, 0.0, 0.0, 0.0, 0.0, 0.0] for i in range(600)]
    every = ["PO-HU", "pPO-HU", "NPO-HU", "PO-NHU"]
    response = api.client.post("/runs", json={"algorithms": every, "trials": 1000, "path": path})
    assert response.status_code == 422, response.text
    assert "4000 lanes × 600 points" in response.json()["detail"][0]["msg"]
    fits = {"algorithms": every, "trials": 1000, "n_points": 500}  # the largest at 500 points
    assert RunCreate.model_validate(fits).steps_total() == 4 * 1000 * 499


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (b'{"q": NaN}', "q"),
        (b'{"q": Infinity}', "q"),
        (b'{"radius": -Infinity}', "radius"),
        (b'{"Q": [[NaN, 0, 0, 0, 0, 0]]}', "Q"),
    ],
)
def test_non_finite_numbers_are_refused(api: ApiServer, body: bytes, field: str) -> None:
    response = api.client.post("/runs", content=body, headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert any(e["loc"][:2] == ["body", field] for e in response.json()["detail"])


@pytest.mark.parametrize(
    "body", [b"", b"{not json", b"[1, 2]", b'"run"', b"\xff\xfe", b"null", b"{" * 10_000]
)
def test_malformed_bodies_are_refused(api: ApiServer, body: bytes) -> None:
    response = api.client.post("/runs", content=body, headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text


@pytest.mark.parametrize(
    "body",
    [
        b'{"q": 0.4, "q": 0.5}',
        b'{"algorithms": ["PO-HU"], "spec": {"n_points": 10, "n_points": 20}}',
        b'{"trials": 1, "Trials": 1, "trials": 1}',
    ],
)
def test_a_member_given_twice_is_refused(api: ApiServer, body: bytes) -> None:
    """As on the bus: which of two equal names counts is the parser's choice, so neither."""
    for path in ("/runs", "/experiments"):
        response = api.client.post(path, content=body, headers={"content-type": "application/json"})
        assert response.status_code == 422, response.text
        assert "given twice" in response.text


def test_undecodable_body_is_a_bad_request(api: ApiServer) -> None:
    response = api.client.post(
        "/runs", content=b"\x80\x81 not text", headers={"content-type": "application/json"}
    )
    assert response.status_code == 400
    assert response.json()["detail"]


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/runs/0123456789abcdef"),
        ("POST", "/runs/0123456789abcdef/cancel"),
        ("GET", "/runs/0123456789abcdef/events"),
        ("GET", "/runs/0123456789abcdef/artifacts"),
        ("GET", "/runs/0123456789abcdef/artifacts/results.csv"),
        ("GET", "/runs/0123456789abcdef/artifacts/recording.mcap"),
    ],
)
def test_unknown_run_is_404(api: ApiServer, method: str, path: str) -> None:
    response = api.client.request(method, path)
    assert response.status_code == 404
    assert "0123456789abcdef" in response.json()["detail"]


def test_missing_artifacts_and_bad_names(api: ApiServer) -> None:
    run_id = api.submit(algorithms=["NPO-HU"], n_points=SHORT)  # recording off
    api.wait(run_id)
    response = api.client.get(f"/runs/{run_id}/artifacts/recording.mcap")
    assert response.status_code == 404
    assert "recording.mcap" in response.json()["detail"]
    response = api.client.get(f"/runs/{run_id}/artifacts/..%2F..%2Fruns.sqlite3")
    assert response.status_code in (404, 422)
    response = api.client.get(f"/runs/{run_id}/artifacts/secrets.txt")
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["path", "name"]


def test_bad_query_parameters(api: ApiServer) -> None:
    for params, field in (({"limit": 0}, "limit"), ({"offset": -1}, "offset"),
                          ({"state": "paused"}, "state")):  # fmt: skip
        response = api.client.get("/runs", params=params)
        assert response.status_code == 422
        assert response.json()["detail"][0]["loc"] == ["query", field]


@pytest.mark.parametrize(
    ("config", "words"),
    [
        # a person's future is unknown: a tracked human needs the predicted reference
        ({"human": "tracked", "algorithms": ["PO-HU"]}, "human: a tracked person's future"),
        ({"human": "tracked", "reference": "predicted"}, "one trial of one algorithm"),
        ({"human": "recorded"}, "human_recording: given exactly when"),
        ({"path_shown": True}, "path_shown: applies to a tracked human"),
    ],
)
def test_a_tracked_human_is_refused_what_a_person_cannot_do(
    api: ApiServer, config: dict[str, Any], words: str
) -> None:
    response = api.client.post("/runs", json={"n_points": SHORT, **config})
    assert response.status_code == 422, response.text
    assert any(words in e["msg"] for e in response.json()["detail"]), response.text


def test_a_person_shown_the_path_is_in_the_record(api: ApiServer) -> None:
    """Nominal with a tracked human, when the person walks the path they were shown: taken,
    and the record says so (here the sim has no tracker for the run's robot: it fails)."""
    config = {"n_points": SHORT, "human": "tracked", "path_shown": True, "algorithms": ["PO-HU"]}
    response = api.client.post("/runs", json=config)
    assert response.status_code == 202, response.text
    run = api.wait(response.json()["id"])
    assert run["config"]["human"] == "tracked"
    assert run["config"]["path_shown"] is True
    assert run["state"] == "failed"
    assert "no handle tracker for robot" in run["error"]
