"""Helpers of the API tests: the API as its own process (``cotransport-planner serve``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx

from cotransport.apps.stack import _die_with_parent, free_port

#: Short trials keep the suite fast: 59 control steps each.
SHORT = 60
TERMINAL = ("finished", "failed", "cancelled", "interrupted")


class ApiServer:
    """``cotransport-planner serve`` on a free loopback port, with its own data dir."""

    def __init__(
        self,
        endpoint: str,
        data_dir: Path,
        log_path: Path,
        env: dict[str, str] | None = None,
        args: tuple[str, ...] = (),
    ) -> None:
        self.port = free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.log_path = log_path
        environment = {k: v for k, v in os.environ.items() if not k.startswith("COTRANSPORT_")}
        environment.update(env or {})
        argv = [
            sys.executable, "-m", "cotransport.services.planner", "serve",
            "--port", str(self.port), "--connect", endpoint, "--data-dir", str(data_dir),
            "--log-level", "warning", *args,
        ]  # fmt: skip
        with log_path.open("ab") as log:
            self.process = subprocess.Popen(
                argv, stdout=log, stderr=subprocess.STDOUT, env=environment,
                preexec_fn=_die_with_parent,
            )  # fmt: skip
        self.client = httpx.Client(base_url=self.base_url, timeout=30.0)

    def wait_ready(self, workers: int = 0, timeout_s: float = 60.0) -> None:
        """Until /healthz answers (and ``workers`` pose workers are live)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            assert self.process.poll() is None, self.log_path.read_text()
            try:
                if self.client.get("/healthz").status_code == 200 and (
                    workers == 0 or self.client.get("/workers").json()["count"] >= workers
                ):
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"API not ready: {self.log_path.read_text()[-2000:]}")

    def submit(self, **config: Any) -> str:
        response = self.client.post("/runs", json=config)
        assert response.status_code == 202, response.text
        run_id: str = response.json()["id"]
        return run_id

    def run(self, run_id: str) -> dict[str, Any]:
        response = self.client.get(f"/runs/{run_id}")
        assert response.status_code == 200, response.text
        body: dict[str, Any] = response.json()
        return body

    def wait(
        self,
        run_id: str,
        until: Callable[[dict[str, Any]], bool] = lambda r: r["state"] in TERMINAL,
        timeout_s: float = 120.0,
    ) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            run = self.run(run_id)
            if until(run):
                return run
            time.sleep(0.05)
        raise TimeoutError(f"run {run_id}: {self.run(run_id)}")

    def events(self, run_id: str, timeout_s: float = 120.0) -> Iterator[tuple[str, Any]]:
        """The server-sent events of a run: (event, data) pairs."""
        return self.events_of(f"/runs/{run_id}/events", timeout_s)

    def events_of(self, path: str, timeout_s: float = 120.0) -> Iterator[tuple[str, Any]]:
        """The server-sent events of a stream: (event, data) pairs."""
        with self.client.stream("GET", path, params={"timeout_s": timeout_s}) as response:
            assert response.status_code == 200, response.read()
            assert response.headers["content-type"].startswith("text/event-stream")
            event = None
            for line in response.iter_lines():
                if line.startswith("event: "):
                    event = line.removeprefix("event: ")
                elif line.startswith("data: ") and event is not None:
                    yield event, json.loads(line.removeprefix("data: "))
                    event = None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> int:
        self.client.close()
        if self.process.poll() is None:
            self.process.send_signal(sig)
        return self.process.wait(timeout_s)
