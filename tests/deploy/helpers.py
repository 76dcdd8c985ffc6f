"""Driving the compose deployment from tests: podman's environment, podman-compose, the API.

The podman toolchain comes from deploy/podman/setup.sh (scripts/setup-system runs it as part
of ``make test``). Without it these tests fail, with the command that sets it up: they are
part of the suite, and a CI machine that cannot run them must not pass quietly.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from cotransport.runtime.recording import read_messages

REPO = Path(__file__).resolve().parents[2]
#: The images' tag: COTRANSPORT_TAG, as for compose, so that checkouts built side by side on
#: one machine do not replace each other's images.
IMAGE_TAG = os.environ.get("COTRANSPORT_TAG", "latest")
#: Without a registry: the Python router instead of eclipse/zenoh, as a user would run it.
PYTHON_ROUTER = ("docker-compose.yml", "deploy/compose.python-router.yml")
PODMAN_ROOT = Path(os.environ.get("COTRANSPORT_PODMAN_ROOT", "/var/tmp/cotransport-podman"))
SETUP = "sudo deploy/podman/setup.sh  (or scripts/setup-system, which `make test` runs)"


def podman_env() -> dict[str, str]:
    """This process's environment plus the toolchain's (the export lines of env.sh)."""
    env_file = PODMAN_ROOT / "env.sh"
    if not env_file.is_file():
        pytest.fail(f"the podman toolchain is not set up ({env_file} missing): run {SETUP}")
    env = dict(os.environ)
    for line in env_file.read_text().splitlines():
        match = re.fullmatch(r"export ([A-Z_]+)=(.*)", line.strip())
        if match:
            name, value = match.groups()
            env[name] = value.replace("$PATH", env.get("PATH", ""))
    for tool in ("podman", "podman-compose"):
        if shutil.which(tool, path=env["PATH"]) is None:
            pytest.fail(f"{tool} not found on the toolchain's PATH: run {SETUP}")
    return env


def run(
    argv: Sequence[str], env: Mapping[str, str], timeout_s: float = 600, check: bool = True
) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        list(argv),
        env=dict(env),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(argv)} exited with {proc.returncode}:\n"
            f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


def wait_for(
    what: str, predicate: Callable[[], Any], timeout_s: float, every_s: float = 0.1
) -> Any:
    """The first truthy value of ``predicate`` within ``timeout_s``; fails naming ``what``."""
    end = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


class ApiError(Exception):
    def __init__(self, status: int, body: str) -> None:
        self.status = status
        super().__init__(f"HTTP {status}: {body[:500]}")


@dataclass
class Api:
    """A small client of the planner's HTTP API, from the host through the published port."""

    base_url: str
    token: str | None

    def request(self, method: str, path: str, body: Any = None, token: str | None = "") -> Any:
        """JSON of the answer (bytes for a non-JSON body); ``token=""`` uses self.token."""
        headers = {"Content-Type": "application/json"}
        bearer = self.token if token == "" else token
        if bearer:
            headers["Authorization"] = f"Bearer {bearer}"
        data = json.dumps(body).encode() if body is not None else None
        request = urllib.request.Request(
            self.base_url + path, data=data, headers=headers, method=method
        )
        try:
            with urllib.request.urlopen(request, timeout=30) as response:
                raw = response.read()
                kind = response.headers.get("Content-Type", "")
        except urllib.error.HTTPError as exc:
            raise ApiError(exc.code, exc.read().decode(errors="replace")) from None
        return json.loads(raw) if kind.startswith("application/json") else raw

    def alive(self) -> bool:
        try:
            return bool(self.request("GET", "/healthz", token=None)["status"] == "ok")
        except (OSError, ApiError):
            return False

    def wait_run(self, run_id: str, timeout_s: float) -> dict[str, Any]:
        def ended() -> dict[str, Any] | None:
            run = self.request("GET", f"/runs/{run_id}")
            return run if run["state"] not in ("queued", "running") else None

        result: dict[str, Any] = wait_for(f"run {run_id} to end", ended, timeout_s, 0.2)
        return result


def image(service: str) -> str:
    return f"localhost/cotransport/{service}:{IMAGE_TAG}"


def api_token_secret(folder: Path) -> str:
    """A new token in ``folder``/api_token, laid out as docs/deploy.md says: the folder
    0700 (no other user of the host gets in), the file 0644 (the image's user reads it)."""
    token = secrets.token_hex(16)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    folder.chmod(0o700)
    (folder / "api_token").write_text(token + "\n")
    (folder / "api_token").chmod(0o644)
    return token


@dataclass(frozen=True)
class Images:
    """The built images: podman's environment and how long the build took (s)."""

    env: dict[str, str]
    build_s: float


@dataclass
class Compose:
    """One compose project of docker-compose.yml plus the test override, under podman."""

    project: str
    env: dict[str, str]
    files: tuple[str, ...] = PYTHON_ROUTER
    timings: dict[str, float] = field(default_factory=dict)
    token: str = ""  # the API's, from the project's secret file

    def __call__(self, *args: str, timeout_s: float = 600, check: bool = True) -> str:
        argv = ["podman-compose", "-p", self.project]
        for name in self.files:
            argv += ["-f", name]
        return run([*argv, *args], self.env, timeout_s, check).stdout

    def podman(self, *args: str, timeout_s: float = 120, check: bool = True) -> str:
        return run(["podman", *args], self.env, timeout_s, check).stdout.strip()

    def containers(self, service: str | None = None, all_states: bool = False) -> list[str]:
        """Container names of the project (of one service), sorted."""
        args = [
            "ps",
            "--format",
            "{{.Names}}",
            "--filter",
            f"label=io.podman.compose.project={self.project}",
        ]
        if all_states:
            args.insert(1, "-a")
        if service is not None:
            args += ["--filter", f"label=com.docker.compose.service={service}"]
        return sorted(n for n in self.podman(*args).splitlines() if n)

    def down(self) -> None:
        """`down --remove-orphans` as docs/deploy.md gives it, timed: no container of the
        project may be left, replicas added by `up --scale` included; then teardown.sh
        (networks, volumes), after which nothing of the project may be left."""
        started = time.monotonic()
        proc = self("down", "--remove-orphans", timeout_s=120, check=False)
        self.timed("down_s", started)
        label = f"label=io.podman.compose.project={self.project}"
        left_by_down = self.podman("ps", "-a", "--format", "{{.Names}}", "--filter", label)
        teardown = ["deploy/podman/teardown.sh", "--volumes", self.project]
        run(teardown, self.env, timeout_s=120)
        assert not left_by_down, (
            f"containers left by `down --remove-orphans`: {left_by_down}\n{proc}"
        )
        for kind in ("ps -a", "network ls", "volume ls"):
            left = self.podman(*kind.split(), "-q", "--filter", label)
            assert not left, f"{kind} after teardown: {left}"

    def timed(self, name: str, started: float) -> float:
        self.timings[name] = round(time.monotonic() - started, 2)
        return self.timings[name]


def in_process_cost(spec: dict[str, object]) -> float:
    """C_total of the trial by the in-process engine (tests/stack/helpers.py)."""
    from stack.helpers import in_process_cost as reference  # tests/ is on sys.path

    return reference(spec)


def submit(api: Api, **config: Any) -> str:
    """POST /runs with a recording; the run's id."""
    run_id: str = api.request("POST", "/runs", {"recording": True, **config})["id"]
    return run_id


def step_sources(recording: bytes, tmp_path: Path, robot: str) -> list[tuple[int, str, set[str]]]:
    """(log time, trial's run id, who scored the step's candidates) of every step event of a
    run's MCAP recording."""
    path = tmp_path / "recording.mcap"
    path.write_bytes(recording)
    steps = []
    for message in read_messages(path):
        if message.topic != f"cotransport/{robot}/events":
            continue
        event = message.json()
        if event["kind"] == "step":
            steps.append((message.log_time_ns, event["run_id"], set(event["sources"])))
    return steps
