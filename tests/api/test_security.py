"""Loopback by default; off loopback only with a token; with a token, every endpoint but
/healthz asks for it."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from cotransport.apps.stack import Stack
from cotransport.services.planner.settings import ApiSettings, is_loopback

from .helpers import SHORT, ApiServer

TOKEN = "a-test-token-of-some-length"
PROTECTED = [
    ("GET", "/runs"),
    ("POST", "/runs"),
    ("GET", "/runs/0123456789abcdef"),
    ("POST", "/runs/0123456789abcdef/cancel"),
    ("GET", "/runs/0123456789abcdef/events"),
    ("GET", "/runs/0123456789abcdef/artifacts"),
    ("GET", "/runs/0123456789abcdef/artifacts/results.csv"),
    ("GET", "/workers"),
    ("GET", "/openapi.json"),
    ("GET", "/docs"),
]


@pytest.fixture(scope="module")
def guarded(stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ApiServer]:
    data = tmp_path_factory.mktemp("guarded")
    server = ApiServer(stack.endpoint, data, data / "api.log", env={"COTRANSPORT_API_TOKEN": TOKEN})
    server.wait_ready()
    yield server
    server.stop()


def test_settings_default_to_loopback() -> None:
    settings = ApiSettings()
    assert settings.host == "127.0.0.1"
    assert settings.token() is None


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost"])
def test_loopback_needs_no_token(host: str) -> None:
    assert is_loopback(host)
    assert ApiSettings(host=host).host == host


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "fetch-base.local"])
def test_other_hosts_need_a_token(host: str) -> None:
    assert not is_loopback(host)
    with pytest.raises(ValidationError, match="COTRANSPORT_API_TOKEN"):
        ApiSettings(host=host)
    assert ApiSettings(host=host, api_token=TOKEN).token() == TOKEN


def test_token_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COTRANSPORT_API_TOKEN", TOKEN)
    monkeypatch.setenv("COTRANSPORT_HOST", "0.0.0.0")
    settings = ApiSettings()
    assert settings.host == "0.0.0.0"
    assert settings.token() == TOKEN
    assert TOKEN not in repr(settings)  # a secret, not logged


def test_token_from_a_file(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A compose secret: the token in a file named by COTRANSPORT_API_TOKEN_FILE, so it is
    in no process environment; the newline `openssl rand -hex 24 > FILE` ends it with is
    not part of it."""
    secret = tmp_path / "api_token"
    secret.write_text(TOKEN + "\n")
    monkeypatch.setenv("COTRANSPORT_API_TOKEN_FILE", str(secret))
    monkeypatch.setenv("COTRANSPORT_HOST", "0.0.0.0")
    settings = ApiSettings()
    assert settings.token() == TOKEN
    assert TOKEN not in repr(settings)
    monkeypatch.setenv("COTRANSPORT_API_TOKEN", TOKEN)  # both: which one was meant?
    with pytest.raises(ValidationError, match="not both"):
        ApiSettings()
    monkeypatch.delenv("COTRANSPORT_API_TOKEN")
    secret.write_text("short\n")
    with pytest.raises(ValidationError, match="api_token"):
        ApiSettings()
    secret.unlink()
    with pytest.raises(ValidationError, match=f"COTRANSPORT_API_TOKEN_FILE: {secret}"):
        ApiSettings()


def test_short_token_is_refused() -> None:
    with pytest.raises(ValidationError, match="api_token"):
        ApiSettings(api_token="short")


def test_serve_refuses_to_start_off_loopback_without_token(tmp_path: Path) -> None:
    """The service exits before it opens anything (no Zenoh session, no socket)."""
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport.services.planner", "serve", "--host", "0.0.0.0",
         "--port", "1", "--data-dir", str(tmp_path / "data"), "--connect", "tcp/127.0.0.1:1"],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "refusing to start" in proc.stderr
    assert "COTRANSPORT_API_TOKEN" in proc.stderr
    assert not (tmp_path / "data").exists()


@pytest.mark.parametrize(("method", "path"), PROTECTED)
def test_token_required(guarded: ApiServer, method: str, path: str) -> None:
    body = {"n_points": SHORT} if method == "POST" else None
    for headers in ({}, {"Authorization": "Bearer wrong-token"}, {"Authorization": TOKEN},
                    {"Authorization": f"Basic {TOKEN}"}):  # fmt: skip
        response = guarded.client.request(method, path, headers=headers, json=body)
        assert response.status_code == 401, (headers, response.text)
        assert response.headers["www-authenticate"] == "Bearer"
    response = guarded.client.request(
        method, path, headers={"Authorization": f"Bearer {TOKEN}"}, json=body
    )
    assert response.status_code != 401


def test_health_needs_no_token(guarded: ApiServer) -> None:
    assert httpx.get(f"{guarded.base_url}/healthz").status_code == 200


def test_a_run_with_the_token(guarded: ApiServer) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    guarded.client.headers.update(auth)
    try:
        run_id = guarded.submit(algorithms=["NPO-HU"], n_points=SHORT)
        assert guarded.wait(run_id)["state"] == "finished"
        assert guarded.client.get(f"/runs/{run_id}/artifacts/results.csv").status_code == 200
    finally:
        del guarded.client.headers["Authorization"]
    assert guarded.client.get(f"/runs/{run_id}").status_code == 401
