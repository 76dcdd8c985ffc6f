"""Load benchmark of the HTTP API: clients poll a run's status and follow its events while
the run executes, and the control loop is checked for missed deadlines.

``cotransport-planner bench-api`` starts a local stack and ``cotransport-planner serve`` as
its own process, runs the same experiment twice (first with no client, then under load)
and prints the API's latency (p50, p99) and the control loop's planning time and deadline
misses of both, side by side. It is a command, not a test: figures, not assertions.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cotransport.apps.stack import free_port, local_stack
from cotransport.extras import requires_extra
from cotransport.numerics.trajectories import TrajectoryName

with requires_extra("api", "HTTP API"):
    import httpx


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--clients", type=int, default=50, help="concurrent clients (50)")
    parser.add_argument(
        "--event-clients", type=int, default=10, help="of the clients, how many follow events"
    )
    parser.add_argument(
        "--interval", type=float, default=0.1, help="a poller's pause between requests (s)"
    )
    parser.add_argument("--trajectory", default="A", choices=[t.value for t in TrajectoryName])
    parser.add_argument("--algorithms", default="PO-HU,NPO-HU")
    parser.add_argument("--trials", type=int, default=1)
    parser.add_argument("--n-points", type=int, default=150)
    parser.add_argument("--clock", default="realtime", choices=["lockstep", "realtime"])
    parser.add_argument("--workers", type=int, default=2, help="pose workers")
    parser.add_argument("--out", default=None, help="logs and data (default: a temp dir)")
    parser.add_argument("--json", help="also write the figures to this file")


@dataclass
class Load:
    """What the clients saw."""

    latencies_s: list[float] = field(default_factory=list)
    errors: int = 0
    events: int = 0
    end_received_ns: list[int] = field(default_factory=list)


async def _get(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, host: str, path: str
) -> int:
    """One GET on a kept-alive HTTP/1.1 connection; the status. A client this small costs
    the load generator little CPU, so the figures are the server's, not the client's."""
    writer.write(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    length = next(
        int(line.split(":", 1)[1]) for line in lines if line.lower().startswith("content-length:")
    )
    await reader.readexactly(length)
    return int(lines[0].split()[1])


async def _poll(
    host: str, port: int, path: str, interval_s: float, load: Load, stop: asyncio.Event
) -> None:
    reader, writer = await asyncio.open_connection(host, port)
    try:
        while not stop.is_set():
            started = time.perf_counter()
            try:
                ok = await _get(reader, writer, f"{host}:{port}", path) == 200
            except (OSError, asyncio.IncompleteReadError, ValueError, StopIteration):
                ok = False
                writer.close()
                reader, writer = await asyncio.open_connection(host, port)
            load.latencies_s.append(time.perf_counter() - started)
            load.errors += not ok
            if interval_s > 0:
                await asyncio.sleep(interval_s)
    finally:
        writer.close()


async def _follow(client: httpx.AsyncClient, url: str, load: Load) -> None:
    try:
        async with client.stream("GET", url) as response:
            async for line in response.aiter_lines():
                if line.startswith("event: progress"):
                    load.events += 1
                elif line.startswith("event: end"):
                    load.end_received_ns.append(time.time_ns())
                    return
    except httpx.HTTPError:
        load.errors += 1


async def _load_run(base_url: str, run_id: str, args: argparse.Namespace) -> tuple[Load, float]:
    load = Load()
    stop = asyncio.Event()
    limits = httpx.Limits(max_connections=args.event_clients + 4)
    async with httpx.AsyncClient(base_url=base_url, limits=limits, timeout=60.0) as client:
        started = time.perf_counter()
        n_events = min(args.event_clients, args.clients)
        followers = [
            asyncio.create_task(_follow(client, f"/runs/{run_id}/events", load))
            for _ in range(n_events)
        ]
        url = httpx.URL(base_url)
        host, port = url.host, url.port or 80
        pollers = [
            asyncio.create_task(_poll(host, port, f"/runs/{run_id}", args.interval, load, stop))
            for _ in range(args.clients - n_events)
        ]
        while True:
            response = await client.get(f"/runs/{run_id}")
            if response.json()["state"] not in ("queued", "running"):
                break
            await asyncio.sleep(0.5)
        stop.set()
        await asyncio.gather(*pollers)
        await asyncio.wait_for(asyncio.gather(*followers), 30.0)
        return load, time.perf_counter() - started


def _wait_for(base_url: str, path: str, ready: Any, timeout_s: float) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            response = httpx.get(base_url + path, timeout=5.0)
            if response.status_code == 200 and ready(response.json()):
                return response.json()
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"{path} not ready within {timeout_s} s")


def _submit(base_url: str, config: dict[str, Any]) -> str:
    response = httpx.post(base_url + "/runs", json=config, timeout=10.0)
    response.raise_for_status()
    run_id: str = response.json()["id"]
    return run_id


def _loop_figures(base_url: str, run_id: str) -> dict[str, Any]:
    run = httpx.get(f"{base_url}/runs/{run_id}", timeout=10.0).json()
    steps = httpx.get(f"{base_url}/runs/{run_id}/artifacts/steps.csv", timeout=10.0)
    plan_us = []
    met = []
    if steps.status_code == 200:
        for row in csv.DictReader(io.StringIO(steps.text)):
            if row["plan_us"]:
                plan_us.append(float(row["plan_us"]))
                met.append(row["deadline_met"] == "True")
    misses = sum(t["deadline_misses"] for t in run["trials"])
    return {
        "state": run["state"],
        "steps": sum(t["steps"] for t in run["trials"]),
        "deadline_misses": misses,
        "every_deadline_met": misses == 0 and all(met),
        "plan_ms_p50": float(np.percentile(plan_us, 50)) / 1e3 if plan_us else None,
        "plan_ms_p99": float(np.percentile(plan_us, 99)) / 1e3 if plan_us else None,
        "finished_ns": _iso_ns(run["finished_at"]),
    }


def _iso_ns(text: str | None) -> int | None:
    from datetime import datetime

    return int(datetime.fromisoformat(text).timestamp() * 1e9) if text else None


def run_benchmark(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="cotransport-bench-api-"))
    config = {
        "trajectory": args.trajectory,
        "algorithms": [a.strip() for a in args.algorithms.split(",") if a.strip()],
        "trials": args.trials,
        "n_points": args.n_points,
        "clock": args.clock,
    }
    port = free_port()
    base_url = f"http://127.0.0.1:{port}"
    with local_stack(out / "logs", workers=args.workers) as stack:
        env = {k: v for k, v in os.environ.items() if k != "COTRANSPORT_API_TOKEN"}
        log = (out / "logs" / "api.log").open("wb")
        server = subprocess.Popen(
            [
                sys.executable, "-m", "cotransport.services.planner", "serve",
                "--port", str(port), "--connect", stack.endpoint,
                "--data-dir", str(out / "data"), "--log-level", "warning",
            ],
            stdout=log, stderr=subprocess.STDOUT, env=env,
        )  # fmt: skip
        try:
            _wait_for(base_url, "/healthz", lambda _: True, 60.0)
            _wait_for(base_url, "/workers", lambda w: w["count"] >= args.workers, 60.0)
            print(
                f"API on {base_url}, {args.workers} pose workers; experiment: {json.dumps(config)}",
                flush=True,
            )
            quiet_id = _submit(base_url, config)
            _wait_for(
                base_url,
                f"/runs/{quiet_id}",
                lambda r: r["state"] not in ("queued", "running"),
                900,
            )
            quiet = _loop_figures(base_url, quiet_id)
            loaded_id = _submit(base_url, config)
            load, seconds = asyncio.run(_load_run(base_url, loaded_id, args))
            loaded = _loop_figures(base_url, loaded_id)
        finally:
            server.terminate()
            server.wait(60)
            log.close()
        del stack
    figures = _report(args, load, seconds, quiet, loaded)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0 if quiet["state"] == loaded["state"] == "finished" else 1


def _report(
    args: argparse.Namespace,
    load: Load,
    seconds: float,
    quiet: dict[str, Any],
    loaded: dict[str, Any],
) -> dict[str, Any]:
    latency_ms = np.asarray(load.latencies_s) * 1e3
    n_events = min(args.event_clients, args.clients)
    lags = [
        (received - loaded["finished_ns"]) / 1e6
        for received in load.end_received_ns
        if loaded["finished_ns"] is not None
    ]
    figures = {
        "clients": args.clients,
        "event_clients": n_events,
        "requests": len(latency_ms),
        "seconds": seconds,
        "requests_per_s": len(latency_ms) / seconds if seconds > 0 else 0.0,
        "latency_ms_p50": float(np.percentile(latency_ms, 50)) if len(latency_ms) else None,
        "latency_ms_p99": float(np.percentile(latency_ms, 99)) if len(latency_ms) else None,
        "latency_ms_max": float(latency_ms.max()) if len(latency_ms) else None,
        "errors": load.errors,
        "progress_events": load.events,
        "end_event_lag_ms_median": float(np.median(lags)) if lags else None,
        "unloaded": {k: v for k, v in quiet.items() if k != "finished_ns"},
        "loaded": {k: v for k, v in loaded.items() if k != "finished_ns"},
    }

    def ms(value: float | None) -> str:
        return f"{value:.2f} ms" if value is not None else "n/a"

    print(
        f"load: {args.clients - n_events} clients polling GET /runs/{{id}} every "
        f"{args.interval:g} s + {n_events} following GET /runs/{{id}}/events, {seconds:.1f} s"
    )
    print(
        f"  GET /runs/{{id}}: {figures['requests']} requests ({figures['requests_per_s']:.0f}/s), "
        f"p50 {ms(figures['latency_ms_p50'])}, p99 {ms(figures['latency_ms_p99'])}, "
        f"max {ms(figures['latency_ms_max'])}, {load.errors} errors"
    )
    print(
        f"  events: {load.events} progress events on {n_events} streams, end event "
        f"{ms(figures['end_event_lag_ms_median'])} after the run ended (median)"
    )
    for name, loop in (("unloaded", quiet), ("loaded  ", loaded)):
        print(
            f"control loop {name}: {loop['steps']} steps, planning p50 {ms(loop['plan_ms_p50'])}, "
            f"p99 {ms(loop['plan_ms_p99'])}, {loop['deadline_misses']} deadline misses"
        )
    print(f"every deadline met under load: {'yes' if loaded['every_deadline_met'] else 'NO'}")
    return figures
