"""Planner service: runs trials through the stack (sim or bridge, predictor, pose workers).

``cotransport-planner run ...`` runs the trials of an experiment and prints each C_total
(one JSON line per trial with ``--json``). ``cotransport-planner serve`` hosts the HTTP API
(FastAPI on uvicorn, ``services/planner/API.md``) that runs experiments on request;
``cotransport-planner bench-api`` measures it under load beside a running experiment.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from typing import Any

import zenoh

from cotransport.apps.options import add_spec_arguments, spec_from_args
from cotransport.errors import CotransportError
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime import zenoh_config
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.process import exit_now, interruptibly, stop_on_signals
from cotransport.runtime.remote import lanes_of, run_batch, trial_lines, trial_summary
from cotransport.spec import Clock, RunSpec
from cotransport.wire.messages import Contract

from .bench_api import add_arguments as add_bench_arguments
from .bench_api import run_benchmark
from .settings import ApiSettings

log = logging.getLogger("cotransport.planner")

#: On SIGTERM the API waits this long for open requests (event streams) before closing them.
GRACEFUL_SHUTDOWN_S = 3
#: A connection must have sent a whole request head this long after it opened (or after its
#: last response): uvicorn alone keeps a silent or half-sent socket open for ever.
REQUEST_HEAD_TIMEOUT_S = 10.0


def local_choice_setting() -> bool:
    """``COTRANSPORT_LOCAL_CHOICE`` (as the API reads it): false sends one robot's steps to
    the workers too."""
    value = os.environ.get("COTRANSPORT_LOCAL_CHOICE", "true").strip().lower()
    if value not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
        raise CotransportError(f"COTRANSPORT_LOCAL_CHOICE={value!r}: true or false")
    return value in ("true", "1", "yes", "on")


def run_trials(args: argparse.Namespace, cancel: threading.Event) -> int:
    """Every algorithm × trial of the run as one batch of lanes through the stack."""
    spec = RunSpec.model_validate_json(args.spec_json) if args.spec_json else spec_from_args(args)
    contract = Contract()
    kinematics = FetchKinematics()
    local_choice = local_choice_setting()
    with zenoh.open(zenoh_config.from_args(args)) as session:
        pool = WorkerPool(
            session, contract, kinematics, deadline_s=args.deadline, local_choice=local_choice
        )
        if args.workers and not pool.wait_for(args.workers, args.setup_timeout):
            log.warning(
                "only %d of %d workers live; missing parts are scored locally",
                len(pool.live()),
                args.workers,
            )
        lanes = lanes_of(spec)
        run_id = f"cli-{uuid.uuid4().hex[:12]}"
        scorer = pool if spec.clock is Clock.REALTIME else pool.lockstep
        started = time.perf_counter()
        result = run_batch(
            session, contract, spec, lanes, args.robot, run_id, scorer, kinematics,
            setup_timeout_s=args.setup_timeout, cancel=cancel,
        )  # fmt: skip
        batch_s = time.perf_counter() - started
        pool.close()
    for line in trial_lines(spec, lanes, result, batch_s):
        if args.json:
            print(json.dumps({**line, "spec": spec.model_dump(mode="json")}), flush=True)
        else:
            print(trial_summary(line), flush=True)
    return 0


def serve_api(args: argparse.Namespace) -> int:
    """Host the API until SIGTERM or SIGINT (uvicorn stops it, finishing the run in progress
    as ``interrupted``)."""
    import uvicorn
    from pydantic import ValidationError

    from .api import create_app
    from .settings import ApiSettings

    overrides = {
        name: value
        for name, value in (("host", args.host), ("port", args.port), ("data_dir", args.data_dir))
        if value is not None
    }
    try:
        settings = ApiSettings(**overrides)
    except ValidationError as exc:
        reasons = "; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())
        print(f"cotransport-planner serve: refusing to start: {reasons}", file=sys.stderr)
        return 2
    # Zenoh is opened before uvicorn starts: a zenoh.open waiting for a router that is not
    # up would hold uvicorn's startup, which SIGTERM cannot interrupt
    conf = zenoh_config.from_args(args)
    stop = stop_on_signals()
    session = interruptibly(stop, "planner API", "reaching the Zenoh network",
                            lambda: zenoh.open(conf))  # fmt: skip
    try:  # the recordings' own: a burst on a recorded key never delays a run
        recording: zenoh.Session | None = zenoh.open(zenoh_config.companion_from_args(args))
    except zenoh.ZError as exc:
        recording = None
        log.warning("recordings share the planner's session (%s)", exc)
    app = create_app(settings, session, recording)
    if stop.is_set():
        exit_now(0)
    http = _head_timeout_protocol()
    # uvicorn stops gracefully on SIGTERM/SIGINT, then raises the signal again with the
    # handlers found at start: with these, a requested stop ends with status 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,  # event streams do not end by themselves
        http=http,
    )
    # closed by the app's lifespan; Zenoh's threads must not outlive it into interpreter
    # shutdown (a hang there made compose SIGKILL the planner)
    exit_now(0)


def _head_timeout_protocol() -> type:
    """uvicorn's h11 protocol, closing connections whose request head is not complete
    within :data:`REQUEST_HEAD_TIMEOUT_S` (slow-loris sockets)."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class HeadTimeoutProtocol(H11Protocol):
        def connection_made(self, transport: Any) -> None:
            super().connection_made(transport)
            self._arm()

        def _arm(self) -> None:
            self._head_timer = self.loop.call_later(REQUEST_HEAD_TIMEOUT_S, self._head_late)

        def _head_late(self) -> None:
            if self.cycle is None or self.cycle.response_complete:  # no request in progress
                self.transport.close()

        def handle_events(self) -> None:
            super().handle_events()
            if self.cycle is not None and not self.cycle.response_complete:
                self._head_timer.cancel()  # a whole head came: the request is served

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._head_timer.cancel()
            self._arm()  # the next request on this connection gets as long

        def connection_lost(self, exc: Exception | None) -> None:
            self._head_timer.cancel()
            super().connection_lost(exc)

    return HeadTimeoutProtocol


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotransport-planner", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run trials through the stack and print C_total")
    zenoh_config.add_arguments(run)
    add_spec_arguments(run)
    run.add_argument("--spec-json", help="the whole RunSpec as JSON (instead of the run's flags)")
    api = ApiSettings.model_fields  # the API's defaults (its settings' environment aside)
    run.add_argument("--robot", default=api["sim_robot"].default)
    run.add_argument("--workers", type=int, default=0, help="wait for this many pose workers")
    deadline_s = api["worker_deadline_s"].default
    run.add_argument(
        "--deadline",
        type=float,
        default=deadline_s,
        help=f"pool deadline per step (s; {deadline_s})",
    )
    setup_s = api["setup_timeout_s"].default
    run.add_argument(
        "--setup-timeout", type=float, default=setup_s,
        help=f"how long to wait for the sim, the predictor and the workers (s; {setup_s})",
    )  # fmt: skip
    run.add_argument("--json", action="store_true", help="one JSON line per trial")

    serve = sub.add_parser("serve", help="host the HTTP API (FastAPI on uvicorn)")
    zenoh_config.add_arguments(serve)
    serve.add_argument(
        "--host", help="address to bind (default COTRANSPORT_HOST or 127.0.0.1; any other "
        "than loopback needs COTRANSPORT_API_TOKEN)",
    )  # fmt: skip
    serve.add_argument("--port", type=int, help="TCP port (default COTRANSPORT_PORT or 8000)")
    serve.add_argument(
        "--data-dir", help="database and artifacts (default COTRANSPORT_DATA_DIR, results/api)"
    )
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])

    bench = sub.add_parser(
        "bench-api", help="50 clients poll the API while an experiment runs: latency, deadlines"
    )
    add_bench_arguments(bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    if args.command == "serve":
        logging.getLogger("cotransport").setLevel(logging.INFO)
        return serve_api(args)
    if args.command == "bench-api":
        return run_benchmark(args)
    cancel = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: cancel.set())
    try:
        return run_trials(args, cancel)
    except CotransportError as exc:
        print(f"cotransport-planner: error: {exc}", file=sys.stderr)
        return 2
