"""The container entrypoint: settings from the environment refused or turned into options,
health as the compose healthcheck sees it, and the service exec'd in its place."""

from __future__ import annotations

import http.server
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cotransport.apps import entrypoint
from cotransport.apps.entrypoint import SettingError, command, health, parse_endpoint
from cotransport.apps.stack import free_port
from cotransport.services.pose_worker import service as pose_worker
from cotransport.wire import keys

CLIENT = {"COTRANSPORT_SERVICE": "pose_worker", "COTRANSPORT_ZENOH_CONNECT": "tcp/router:7447"}


def args_of(env: dict[str, str], *args: str) -> list[str]:
    """The service's arguments (after ``python -m MODULE``)."""
    argv = command(env, args)
    assert argv[:2] == [sys.executable, "-m"]
    return argv[3:]


def refusal(env: dict[str, str], *args: str) -> SettingError:
    with pytest.raises(SettingError) as info:
        command(env, args)
    return info.value


@pytest.mark.parametrize(
    ("text", "host", "port"),
    [
        ("tcp/router:7447", "router", 7447),
        ("tls/10.0.0.1:7448", "10.0.0.1", 7448),
        ("tcp/[::1]:7447", "::1", 7447),
        ("tcp/planner-host.lan:1#iface=eth0", "planner-host.lan", 1),
        ("udp/0.0.0.0:65535", "0.0.0.0", 65535),
    ],
)
def test_endpoints_accepted(text: str, host: str, port: int) -> None:
    endpoint = parse_endpoint(text, "X")
    assert (endpoint.host, endpoint.port) == (host, port)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("router:7447", "PROTOCOL/HOST:PORT"),
        ("tcp/router", "HOST:PORT"),
        ("tcp/router:0", "not in 1-65535"),
        ("tcp/router:70000", "not in 1-65535"),
        ("tcp/router:http", "HOST:PORT"),
        ("http/router:7447", "PROTOCOL one of"),
        ("tcp/bad_host!:7447", "not a host name"),
        ("tcp/:7447", "HOST:PORT"),
    ],
)
def test_bad_endpoints_refused_naming_the_variable(text: str, why: str) -> None:
    error = refusal({**CLIENT, "COTRANSPORT_ZENOH_CONNECT": f"tcp/ok:1, {text}"})
    assert error.variable == "COTRANSPORT_ZENOH_CONNECT"
    assert why in error.problem
    assert text in error.problem


def test_client_options_appended() -> None:
    env = {**CLIENT, "COTRANSPORT_ZENOH_CONNECT": "tcp/a:7447,tcp/b:7447"}
    assert args_of(env) == [
        "--mode",
        "client",
        "--connect",
        "tcp/a:7447",
        "--connect",
        "tcp/b:7447",
    ]
    argv = command(env, [])
    assert argv[2] == "cotransport.services.pose_worker"


def test_a_client_without_a_router_is_refused() -> None:
    error = refusal({"COTRANSPORT_SERVICE": "sim"})
    assert error.variable == "COTRANSPORT_ZENOH_CONNECT"
    assert "tcp/router:7447" in error.problem
    # an explicit --connect on the command line is enough
    assert args_of({"COTRANSPORT_SERVICE": "sim"}, "--connect", "tcp/x:1")[-2:] == [
        "--mode",
        "client",
    ]


def test_unknown_service_and_mode_refused() -> None:
    assert refusal({**CLIENT, "COTRANSPORT_SERVICE": "planer"}).variable == "COTRANSPORT_SERVICE"
    assert refusal({**CLIENT, "COTRANSPORT_ZENOH_MODE": "server"}).variable == (
        "COTRANSPORT_ZENOH_MODE"
    )
    router = {"COTRANSPORT_SERVICE": "router", "COTRANSPORT_ZENOH_LISTEN": "tcp/0.0.0.0:7447"}
    assert refusal({**router, "COTRANSPORT_ZENOH_MODE": "client"}).variable == (
        "COTRANSPORT_ZENOH_MODE"
    )


def test_router_listens_and_has_no_mode_option() -> None:
    env = {"COTRANSPORT_SERVICE": "router", "COTRANSPORT_ZENOH_LISTEN": "tcp/0.0.0.0:7447"}
    assert args_of(env, "--zenoh-config", "r.json5") == [
        "--zenoh-config",
        "r.json5",
        "--listen",
        "tcp/0.0.0.0:7447",
    ]
    assert refusal({"COTRANSPORT_SERVICE": "router"}).variable == "COTRANSPORT_ZENOH_LISTEN"


def test_zenoh_options_follow_the_subcommand_that_takes_them() -> None:
    planner = {**CLIENT, "COTRANSPORT_SERVICE": "planner"}
    assert args_of(planner, "serve")[:3] == ["serve", "--mode", "client"]
    assert args_of(planner, "run", "--trials", "1")[:4] == ["run", "--trials", "1", "--mode"]
    recorder = {**CLIENT, "COTRANSPORT_SERVICE": "recorder"}
    assert args_of(recorder, "repair", "a.mcap", "--out", "b.mcap") == [
        "repair",
        "a.mcap",
        "--out",
        "b.mcap",
    ]


def test_worker_id_from_the_environment() -> None:
    assert args_of({**CLIENT, "COTRANSPORT_WORKER_ID": "host-b_1"})[-2:] == ["--id", "host-b_1"]
    for bad in ("a/b", "a.b", "x" * 65):
        error = refusal({**CLIENT, "COTRANSPORT_WORKER_ID": bad})
        assert error.variable == "COTRANSPORT_WORKER_ID"
    assert keys.WORKER_ID.pattern == entrypoint.WORKER_ID  # the pool's, without importing it


def test_a_worker_id_the_pool_would_ignore_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    """The planner ignores a token whose id is not ``[A-Za-z0-9_-]{1,64}``: the worker says
    so at once instead of serving unseen; its default id (host and pid) is always one."""
    with pytest.raises(SystemExit) as exit_:
        pose_worker.main(["--id", "w.1"])
    assert exit_.value.code == 2
    assert "[A-Za-z0-9_-]{1,64}" in capsys.readouterr().err
    assert keys.WORKER_ID.fullmatch(pose_worker.default_worker_id())


def test_config_file_must_be_readable(tmp_path: Path) -> None:
    error = refusal({**CLIENT, "COTRANSPORT_ZENOH_CONFIG": str(tmp_path / "missing.json5")})
    assert error.variable == "COTRANSPORT_ZENOH_CONFIG"
    plain = tmp_path / "plain.json5"
    plain.write_text("{ mode: 'client' }")
    assert args_of({**CLIENT, "COTRANSPORT_ZENOH_CONFIG": str(plain)})[-2:] == [
        "--zenoh-config",
        str(plain),
    ]


def tls_config(tmp_path: Path, side: str, present: set[str]) -> Path:
    """A config naming the CA and this node's files of ``side``; only ``present`` exist."""
    names = entrypoint.TLS_FILES[side]
    for key in names:
        if key in present:
            (tmp_path / f"{key}.pem").write_text("x")
    body = ", ".join(f'{key}: "{tmp_path / f"{key}.pem"}"' for key in names)
    path = tmp_path / f"{side}.json5"
    path.write_text(f"{{ transport: {{ link: {{ tls: {{ {body}, enable_mtls: true }} }} }} }}")
    return path


def test_tls_endpoint_needs_its_files(tmp_path: Path) -> None:
    tls = {**CLIENT, "COTRANSPORT_ZENOH_CONNECT": "tls/router:7448"}
    assert "needs a Zenoh config file" in refusal(tls).problem
    all_files = set(entrypoint.TLS_FILES["connect"])
    complete = tls_config(tmp_path, "connect", all_files)
    assert args_of({**tls, "COTRANSPORT_ZENOH_CONFIG": str(complete)})[-1] == str(complete)
    (tmp_path / "connect_private_key.pem").unlink()
    error = refusal({**tls, "COTRANSPORT_ZENOH_CONFIG": str(complete)})
    assert "connect_private_key" in error.problem
    assert "does not exist" in error.problem
    unparsable = tmp_path / "bad.json5"
    unparsable.write_text("{ transport: ")
    assert "bad.json5" in refusal({**tls, "COTRANSPORT_ZENOH_CONFIG": str(unparsable)}).problem


def test_a_folder_in_place_of_a_tls_file_is_refused(tmp_path: Path) -> None:
    """What compose leaves where a bind mount's source was missing: an empty folder, which
    passes a readability check and makes Zenoh wait forever. The real entrypoint exits 2."""
    config = tls_config(tmp_path, "connect", set(entrypoint.TLS_FILES["connect"]))
    key = tmp_path / "connect_private_key.pem"
    key.unlink()
    key.mkdir()
    env = {**CLIENT, "COTRANSPORT_ZENOH_CONNECT": "tls/router:7448",
           "COTRANSPORT_ZENOH_CONFIG": str(config)}  # fmt: skip
    assert "is not a regular file" in refusal(env).problem
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.entrypoint"],
        env={**os.environ, **env}, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert f"connect_private_key = {key} is not a regular file" in proc.stderr
    env["COTRANSPORT_ZENOH_CONFIG"] = str(tmp_path)  # the config file itself
    assert "is not a regular file" in refusal(env).problem


def test_tls_listener_needs_the_listen_side(tmp_path: Path) -> None:
    config = tls_config(tmp_path, "connect", set(entrypoint.TLS_FILES["connect"]))
    env = {
        "COTRANSPORT_SERVICE": "router",
        "COTRANSPORT_ZENOH_LISTEN": "tls/0.0.0.0:7448",
        "COTRANSPORT_ZENOH_CONFIG": str(config),
    }
    assert "listen_certificate is not set" in refusal(env).problem


# ---------------------------------------------------------------------- health


@pytest.fixture
def listener() -> Iterator[socket.socket]:
    with socket.create_server(("127.0.0.1", free_port())) as server:
        yield server


def test_router_health_is_listening(listener: socket.socket) -> None:
    port = listener.getsockname()[1]
    env = {"COTRANSPORT_SERVICE": "router", "COTRANSPORT_ZENOH_LISTEN": f"tcp/0.0.0.0:{port}"}
    assert str(port) in health(env, running=[])
    env["COTRANSPORT_ZENOH_LISTEN"] = f"tcp/0.0.0.0:{free_port()}"
    with pytest.raises(SettingError, match="not listening"):
        health(env, running=[])


def test_client_health_is_a_connection_to_the_router(listener: socket.socket) -> None:
    port = listener.getsockname()[1]
    env = {**CLIENT, "COTRANSPORT_ZENOH_CONNECT": f"tcp/127.0.0.1:{port}"}
    with pytest.raises(SettingError, match="no connection"):
        health(env, running=[])
    with socket.create_connection(("127.0.0.1", port)):
        assert str(port) in health(env, running=[])


def test_planner_serve_health_asks_healthz(listener: socket.socket) -> None:
    router_port = listener.getsockname()[1]
    answers = {"/healthz": 200}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(answers.get(self.path, 404))
            self.end_headers()

        def log_message(self, *_: object) -> None:
            pass

    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler) as api:
        threading.Thread(target=api.serve_forever, daemon=True).start()
        env = {
            "COTRANSPORT_SERVICE": "planner",
            "COTRANSPORT_ZENOH_CONNECT": f"tcp/127.0.0.1:{router_port}",
            "COTRANSPORT_PORT": str(api.server_address[1]),
        }
        with socket.create_connection(("127.0.0.1", router_port)):
            assert "connected" in health(env, running=["python", "-m", "x", "serve"])
            answers["/healthz"] = 503
            with pytest.raises(SettingError, match="503"):
                health(env, running=["python", "-m", "x", "serve"])
            # `planner run` has no API to ask
            assert "connected" in health(env, running=["python", "-m", "x", "run"])
        api.shutdown()


# ---------------------------------------------------------------------- main


def test_check_prints_the_command(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for name, value in CLIENT.items():
        monkeypatch.setenv(name, value)
    assert entrypoint.main(["--check", "--id", "w1"]) == 0
    assert capsys.readouterr().out.split()[-7:] == [
        "cotransport.services.pose_worker",
        "--id",
        "w1",
        "--mode",
        "client",
        "--connect",
        "tcp/router:7447",
    ]
    monkeypatch.setenv("COTRANSPORT_ZENOH_CONNECT", "tcp/router")
    assert entrypoint.main([]) == 2
    assert "refusing to start: COTRANSPORT_ZENOH_CONNECT" in capsys.readouterr().err


def test_the_service_replaces_the_entrypoint_and_stops_on_sigterm() -> None:
    """The router as a container runs it: exec'd (same pid), healthy, gone soon after SIGTERM."""
    port = free_port()
    env = {
        **os.environ,
        "COTRANSPORT_SERVICE": "router",
        "COTRANSPORT_ZENOH_LISTEN": f"tcp/127.0.0.1:{port}",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "cotransport.apps.entrypoint"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                health(env, running=[])
                break
            except SettingError:
                time.sleep(0.1)
        cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().split(b"\0")
        assert b"cotransport.apps.router" in cmdline  # the same process, now the router
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert time.monotonic() - started < 5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        assert proc.stdout is not None
        proc.stdout.close()
