"""The API refuses requests a web page could make the operator's browser send: to a DNS name
rebound to loopback, cross-site, or with a body that is not JSON (``services/planner/guard.py``);
and tokens that are white space."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pydantic import ValidationError

from cotransport.apps.stack import Stack
from cotransport.services.planner.guard import host_of, origin_of
from cotransport.services.planner.settings import ApiSettings

from .helpers import ApiServer

REAL_ROBOT = {"target": "fetch", "confirm_real_robot": True, "clock": "realtime"}


def runs_count(api: ApiServer) -> int:
    return int(api.client.get("/runs").json()["count"])


def test_a_rebound_dns_name_is_refused(api: ApiServer) -> None:
    before = runs_count(api)
    for host in ("evil.example:8000", "evil.example", "127.0.0.1.evil.example", "", "[::2]:80"):
        response = api.client.post("/runs", json=REAL_ROBOT, headers={"Host": host})
        assert response.status_code == 400, (host, response.text)
        assert "COTRANSPORT_ALLOWED_HOSTS" in response.json()["detail"]
    assert runs_count(api) == before  # nothing was queued, the robot not touched


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "[::1]", "LOCALHOST"])
def test_loopback_names_are_served(api: ApiServer, host: str) -> None:
    response = api.client.get("/healthz", headers={"Host": f"{host}:{api.port}"})
    assert response.status_code == 200


@pytest.mark.parametrize("origin", ["http://evil.example", "https://evil.example:8000", "null"])
def test_a_cross_site_post_is_refused(api: ApiServer, origin: str) -> None:
    before = runs_count(api)
    for path, body in (("/runs", {"n_points": 20}), ("/runs/0123456789abcdef/cancel", None)):
        response = api.client.post(path, json=body, headers={"Origin": origin})
        assert response.status_code == 403, (path, response.text)
    assert runs_count(api) == before
    # reading is not state-changing: the same origin may GET (the browser keeps the answer
    # from the page unless CORS allows it, and the API sends no CORS headers)
    assert api.client.get("/workers", headers={"Origin": origin}).status_code == 200


def test_another_origin_on_loopback_is_refused(api: ApiServer) -> None:
    """A page on another port of loopback, or reached by another name or scheme, is another
    site: a simple form POST from it cannot cancel runs."""
    before = runs_count(api)
    others = (
        "http://127.0.0.1:9999",
        f"https://127.0.0.1:{api.port}",
        f"http://localhost:{api.port}",
        "http://127.0.0.1",
        f"http://127.0.0.1:{api.port}x",
    )
    for origin in others:
        for path, body in (("/runs", {"n_points": 20}), ("/runs/0123456789abcdef/cancel", None)):
            response = api.client.post(path, json=body, headers={"Origin": origin})
            assert response.status_code == 403, (origin, path, response.text)
    assert runs_count(api) == before
    own = api.client.post(
        "/runs/0123456789abcdef/cancel",
        headers={"Origin": f"http://localhost:{api.port}", "Host": f"localhost:{api.port}"},
    )
    assert own.status_code == 404  # the name it was reached by is its own origin


def test_a_same_origin_post_is_served(api: ApiServer) -> None:
    origin = f"http://127.0.0.1:{api.port}"
    response = api.client.post("/runs/0123456789abcdef/cancel", headers={"Origin": origin})
    assert response.status_code == 404  # past the guard: the run does not exist


@pytest.mark.parametrize(
    "origin",
    [
        "http://127.0.0.1:{other}",  # any other server on loopback: another origin
        "http://localhost:{port}",  # another name of the same socket: another origin too
        "http://127.0.0.1",  # port 80
    ],
)  # (the scheme is not compared: behind a proxy the API does not know its own)
def test_only_the_apis_own_origin_may_post(api: ApiServer, origin: str) -> None:
    before = runs_count(api)
    origin = origin.format(port=api.port, other=api.port + 1)
    for path, body in (("/runs", {"n_points": 20}), ("/runs/0123456789abcdef/cancel", None)):
        response = api.client.post(path, json=body, headers={"Origin": origin})
        assert response.status_code == 403, (origin, path, response.text)
    assert runs_count(api) == before


@pytest.mark.parametrize(
    "content_type", ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data", ""]
)
def test_a_body_must_be_json(api: ApiServer, content_type: str) -> None:
    before = runs_count(api)
    headers = {"Content-Type": content_type} if content_type else {}
    response = api.client.post("/runs", content=b'{"n_points": 20}', headers=headers)
    assert response.status_code == 415, response.text
    assert runs_count(api) == before
    ok = api.client.post("/runs", content=b'{"n_points": 0}', headers={
        "Content-Type": "application/json; charset=utf-8"})  # fmt: skip
    assert ok.status_code == 422  # past the guard, refused by the model


def test_other_hosts_by_setting(stack: Stack, tmp_path: Path) -> None:
    env = {"COTRANSPORT_ALLOWED_HOSTS": "robot-lab.local, 127.0.0.1"}
    server = ApiServer(stack.endpoint, tmp_path, tmp_path / "api.log", env=env)
    try:
        server.wait_ready()
        ok = server.client.get("/healthz", headers={"Host": "robot-lab.local:8000"})
        assert ok.status_code == 200
        refused = server.client.get("/healthz", headers={"Host": "localhost"})
        assert refused.status_code == 400
    finally:
        server.stop()


def test_host_names_are_read_as_browsers_write_them() -> None:
    assert host_of("127.0.0.1:8000") == "127.0.0.1"
    assert host_of("[::1]:8000") == "::1"
    assert host_of("[::1]") == "::1"
    assert host_of("Example.COM") == "example.com"
    assert host_of("::1") == "::1"  # bare IPv6 (no port can follow it)
    assert host_of("[::1") == ""
    assert origin_of("http://127.0.0.1") == ("http", "127.0.0.1", 80)
    assert origin_of("HTTPS://[::1]:8443") == ("https", "::1", 8443)
    assert origin_of("null") is None
    assert origin_of("http://127.0.0.1:99999") is None


@pytest.mark.parametrize(
    "token", [" " * 16, "\t" * 20, " a-token-of-16-chars", "a token of sixteen"]
)
def test_a_token_of_white_space_is_refused(token: str) -> None:
    with pytest.raises(ValidationError, match="white space"):
        ApiSettings(api_token=token)


def test_silent_sockets_are_closed(api: ApiServer) -> None:
    """Sockets that send nothing, or half a request head, are closed by the API after
    ``REQUEST_HEAD_TIMEOUT_S`` (10 s); uvicorn alone keeps them for ever."""
    sockets = []
    for i in range(40):
        s = socket.create_connection(("127.0.0.1", api.port), timeout=30)
        if i % 2:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finished
        sockets.append(s)
    started = time.monotonic()
    closed = 0
    for s in sockets:
        try:
            closed += s.recv(1024) == b""  # EOF: the server closed it
        except ConnectionResetError:
            closed += 1
        s.close()
    waited = time.monotonic() - started
    assert closed == len(sockets)
    assert 5 < waited < 25
    assert api.client.get("/healthz").status_code == 200  # and it still serves
