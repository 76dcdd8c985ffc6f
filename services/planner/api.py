"""The planner's HTTP API (FastAPI): submit runs and experiments, follow them, fetch results.

Routers per resource (runs, workers, health); the app holds one Zenoh session, the
pose-worker pool, the SQLite store and the executor for its lifetime. The JSON handlers run
on the event loop: what they read is in memory or a SQLite lookup of well under a
millisecond, cheaper than a hop to the thread pool; downloads run in the pool, and so does
the validation of an experiment's body (every cell of its grid is checked as a run). Errors
of the executor are turned into HTTP answers here and nowhere else: unknown run 404, a
request the run's state forbids 409, a full queue 429; pydantic answers 422 naming the field.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path as FilePath
from typing import Annotated, Any

import zenoh
from pydantic import BaseModel, ValidationError, WithJsonSchema

from cotransport import __version__ as cotransport_version
from cotransport.apps.experiments import Sweep
from cotransport.extras import requires_extra
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.runtime.fleet import SimFleet
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.process import close_within
from cotransport.wire.messages import Contract

from . import artifacts
from .executor import (
    TABLE_JSON,
    QueueFullError,
    RunConflictError,
    RunExecutor,
    UnknownRunError,
)
from .guard import RequestGuard, UniqueKeysRoute
from .models import (
    MEDIA_TYPES,
    ArtifactName,
    ArtifactPublic,
    ArtifactsPublic,
    ErrorPublic,
    ExperimentArtifact,
    ExperimentCreate,
    ExperimentPublic,
    ExperimentsPublic,
    Health,
    JobKind,
    Progress,
    RunCreate,
    RunPublic,
    RunsPublic,
    RunState,
    SimPublic,
    SimsPublic,
    Units,
    WorkerPublic,
    WorkersPublic,
)
from .settings import ApiSettings
from .store import RunRow, RunStore

with requires_extra("api", "HTTP API"):
    from fastapi import (
        APIRouter,
        Body,
        Depends,
        FastAPI,
        HTTPException,
        Path,
        Query,
        Request,
        status,
    )
    from fastapi.concurrency import run_in_threadpool
    from fastapi.exceptions import RequestValidationError
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.responses import (
        FileResponse,
        HTMLResponse,
        JSONResponse,
        Response,
        StreamingResponse,
    )
    from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

#: How often an event stream looks for progress (s): at most 10 events a second per client.
EVENT_POLL_S = 0.1
#: An event stream sends a comment this often when nothing changes (keeps proxies open).
KEEPALIVE_S = 15.0
#: On shutdown, how long the job in progress may take to stop at its next step.
STOP_JOBS_S = 3.0

RunId = Annotated[str, Path(description="The run's id.", min_length=1, max_length=64)]


@dataclass
class Services:
    """What the app holds while it runs."""

    settings: ApiSettings
    session: zenoh.Session
    pool: WorkerPool
    fleet: SimFleet
    store: RunStore
    executor: RunExecutor
    views: RunViews
    recording_session: zenoh.Session | None = None  # the recordings' own (closed with it)


async def services(request: Request) -> Services:
    held: Services = request.app.state.services
    return held


Held = Annotated[Services, Depends(services)]
#: An event stream's ``timeout_s`` query parameter.
StreamTimeout = Annotated[
    float, Query(gt=0, le=86400, description="Close the stream after this long (s).")
]

bearer = HTTPBearer(
    auto_error=False,
    description="COTRANSPORT_API_TOKEN; required by every endpoint but /healthz when set.",
)


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    expected = request.app.state.settings.token()
    if expected is None:
        return
    given = credentials.credentials if credentials is not None else ""
    if not secrets.compare_digest(given.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


#: Errors are JSON on every route, also where the route's own answer is not (events, files).
ERROR_JSON = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorPublic"}}}
NOT_FOUND_JSON: dict[int | str, dict[str, Any]] = {
    404: {"description": "No run with this id.", "content": ERROR_JSON}
}
UNAUTHORIZED: dict[int | str, dict[str, Any]] = {
    401: {"description": "A token is set and the request lacks it.", "content": ERROR_JSON}
}
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "No run with this id."}
}


def _time(ns: int) -> datetime:
    return datetime.fromtimestamp(ns / 1e9, UTC)


def _maybe_time(ns: int | None) -> datetime | None:
    return _time(ns) if ns is not None else None


def run_public(held: Services, row: RunRow) -> RunPublic:
    """A run as the API shows it: the stored row, with the live step count while it runs."""
    trials = held.store.trials(row.id)
    live = held.executor.live(row.id) if not row.state.terminal else None
    config = row.config
    assert isinstance(config, RunCreate)  # _row() checked the kind
    running = live is not None and row.state is RunState.RUNNING
    progress = Progress(
        steps_done=max(row.steps_done, live.steps_done if live is not None else 0),
        steps_total=config.steps_total(),
        trials_done=len(trials),
        trials_total=len(config.algorithms) * config.trials,
        algorithm=live.algorithm if running and live is not None else None,
        trial=live.trial if running and live is not None else None,
    )
    return RunPublic(
        id=row.id,
        state=row.state,
        created_at=_time(row.created_ns),
        started_at=_maybe_time(row.started_ns),
        finished_at=_maybe_time(row.finished_ns),
        config=config,
        robot=row.robot,
        progress=progress,
        results=artifacts.algorithm_results(config, trials),
        trials=trials,
        error=row.error,
        rejected=row.rejected or {},
    )


class RunViews:
    """The JSON of ``GET /runs/{id}`` of recent runs, remade only when a run has changed: a
    queued or running run changes with its live version, an ended one never again."""

    def __init__(self, size: int = 1024) -> None:
        self.size = size
        self._views: OrderedDict[str, tuple[object, bytes]] = OrderedDict()

    def get(self, held: Services, run_id: str) -> bytes:
        live = held.executor.live(run_id)
        key: object = ("live", live.version) if live is not None else "ended"
        cached = self._views.get(run_id)
        if cached is not None and cached[0] == key:
            self._views.move_to_end(run_id)
            return cached[1]
        row = _row(held, run_id)
        if live is None and not row.state.terminal:
            key = None  # between two states: do not keep
        view = run_public(held, row).model_dump_json().encode()
        self._views[run_id] = (key, view)
        self._views.move_to_end(run_id)
        while len(self._views) > self.size:
            self._views.popitem(last=False)
        return view


def _row(held: Services, run_id: str, kind: JobKind = JobKind.RUN) -> RunRow:
    row = held.store.get(run_id)
    if row is None or row.kind is not kind:
        raise UnknownRunError(run_id)
    return row


def experiment_public(held: Services, row: RunRow) -> ExperimentPublic:
    """An experiment as the API shows it: progress from memory while it runs, units from its
    directory, Table I's rows once it has finished."""
    config = row.config
    assert isinstance(config, ExperimentCreate)  # _row() checked the kind
    live = held.executor.live(row.id) if not row.state.terminal else None
    running = live is not None and row.state is RunState.RUNNING
    lanes = config.cell_count() * len(config.run.algorithms) * config.run.trials
    out = held.executor.run_dir(row.id)
    units_total = Sweep(config, chunk=artifacts.EXPERIMENT_CHUNK).unit_count()
    table = out / TABLE_JSON
    rows = json.loads(table.read_text()) if row.state is RunState.FINISHED else []
    return ExperimentPublic(
        id=row.id,
        state=row.state,
        created_at=_time(row.created_ns),
        started_at=_maybe_time(row.started_ns),
        finished_at=_maybe_time(row.finished_ns),
        config=config,
        progress=Progress(
            steps_done=max(row.steps_done, live.steps_done if live is not None else 0),
            steps_total=config.steps_total(),
            trials_done=live.trials_done if running and live is not None else 0,
            trials_total=lanes,
        ),
        units=Units(done=len(list((out / "units").glob("*.npz"))), total=units_total),
        table=rows,
        error=row.error,
    )


# ---------------------------------------------------------------------- health

health_router = APIRouter(tags=["health"])


@health_router.get("/healthz", summary="Liveness (no token needed)")
async def healthz(held: Held) -> Health:
    return Health(status="ok", queued=held.executor.queued_count(), running=held.executor.running)


# ---------------------------------------------------------------------- runs

runs_router = APIRouter(
    route_class=UniqueKeysRoute,
    prefix="/runs",
    tags=["runs"],
    dependencies=[Depends(require_token)],
    responses=UNAUTHORIZED,
)


@runs_router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Submit a run or experiment",
    responses={
        202: {"description": "Queued; Location names the run."},
        400: {"model": ErrorPublic, "description": "The body is not UTF-8 (or UTF-16/32) JSON."},
        429: {"model": ErrorPublic, "description": "Too many runs queued."},
    },
)
async def create_run(config: RunCreate, held: Held, response: Response) -> RunPublic:
    run_id = held.executor.submit(config)
    response.headers["Location"] = f"/runs/{run_id}"
    return run_public(held, _row(held, run_id))


@runs_router.get("", summary="List runs, newest first")
async def list_runs(
    held: Held,
    limit: Annotated[int, Query(ge=1, le=1000, description="Runs per page.")] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9, description="Runs to skip.")] = 0,
    state: Annotated[RunState | None, Query(description="Only runs in this state.")] = None,
) -> RunsPublic:
    rows = held.store.page(JobKind.RUN, limit, offset, state)
    return RunsPublic(runs=[run_public(held, r) for r in rows], count=len(rows))


@runs_router.get(
    "/{run_id}",
    summary="A run: state, progress, results",
    response_model=RunPublic,
    responses=NOT_FOUND,
)
async def get_run(run_id: RunId, held: Held) -> Response:
    """Clients poll this one: its JSON is made once per change of the run, not per request."""
    return Response(held.views.get(held, run_id), media_type="application/json")


@runs_router.post(
    "/{run_id}/cancel",
    summary="Cancel a queued or running run",
    status_code=status.HTTP_202_ACCEPTED,
    responses={
        **NOT_FOUND,
        409: {"model": ErrorPublic, "description": "The run has ended already."},
    },
)
async def cancel_run(run_id: RunId, held: Held) -> RunPublic:
    """A queued run is cancelled at once; a running one at its next control step (its
    state reads ``running`` until then)."""
    held.executor.cancel(run_id)
    return run_public(held, _row(held, run_id))


class EventStreamResponse(StreamingResponse):
    media_type = "text/event-stream"


def _sse(event: str, data: dict[str, Any], event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


@runs_router.get(
    "/{run_id}/events",
    summary="Progress as server-sent events",
    response_class=EventStreamResponse,
    responses={
        200: {
            "description": "`event: progress` with the run's state and progress whenever it "
            "changes (at most 10 a second), then one `event: end` with the whole run.",
            "content": {"text/event-stream": {"schema": {"type": "string"}}},
        },
        **NOT_FOUND_JSON,
    },
)
async def run_events(
    run_id: RunId,
    held: Held,
    timeout_s: StreamTimeout = 3600.0,
) -> EventStreamResponse:
    _row(held, run_id)
    return progress_stream(held, run_id, lambda row: run_public(held, row), timeout_s)


def progress_stream(
    held: Services,
    run_id: str,
    final: Callable[[RunRow], BaseModel],
    timeout_s: float,
) -> EventStreamResponse:
    """``progress`` events while a job is queued or running, then ``end`` with ``final``."""
    kind = held.store.get(run_id)
    total = kind.config.steps_total() if kind is not None else 0

    async def stream() -> AsyncIterator[str]:
        end = time.monotonic() + timeout_s
        last_version = -1
        last_sent = time.monotonic()
        while time.monotonic() < end:
            live = held.executor.live(run_id)
            if live is None:  # neither queued nor running (any more)
                row = held.store.get(run_id)
                if row is not None and row.state.terminal:
                    yield _sse("end", final(row).model_dump(mode="json"))
                    return
            elif live.version != last_version:
                last_version = live.version
                last_sent = time.monotonic()
                progress = {
                    "state": live.state.value,
                    "steps_done": live.steps_done,
                    "steps_total": total,
                    "trials_done": live.trials_done,
                    "algorithm": live.algorithm.value if live.algorithm else None,
                    "trial": live.trial,
                }
                yield _sse("progress", progress, live.version)
            elif time.monotonic() - last_sent > KEEPALIVE_S:
                last_sent = time.monotonic()
                yield ": keepalive\n\n"
            await asyncio.sleep(EVENT_POLL_S)

    return EventStreamResponse(stream(), headers={"Cache-Control": "no-cache"})


@runs_router.get("/{run_id}/artifacts", summary="What can be downloaded", responses=NOT_FOUND)
async def list_artifacts(run_id: RunId, held: Held) -> ArtifactsPublic:
    _row(held, run_id)
    found = []
    for name in ArtifactName:
        size = _artifact_size(held, run_id, name)
        if size is not None:
            found.append(
                ArtifactPublic(
                    name=name,
                    media_type=MEDIA_TYPES[name],
                    size_bytes=size,
                    url=f"/runs/{run_id}/artifacts/{name.value}",
                )
            )
    return ArtifactsPublic(artifacts=found)


def _artifact_size(held: Services, run_id: str, name: ArtifactName) -> int | None:
    if name in (ArtifactName.RESULTS, ArtifactName.TRIALS):
        return len(_table(held, run_id, name).encode())
    row = held.store.get(run_id)
    if name is ArtifactName.RECORDING and row is not None and not row.state.terminal:
        return None  # still being written
    path = held.executor.run_dir(run_id) / name.value
    return path.stat().st_size if path.is_file() else None


def _table(held: Services, run_id: str, name: ArtifactName) -> str:
    config = _row(held, run_id).config
    assert isinstance(config, RunCreate)  # _row() checked the kind
    trials = held.store.trials(run_id)
    if name is ArtifactName.RESULTS:
        return artifacts.results_csv(config, trials)
    return artifacts.trials_csv(trials)


@runs_router.get(
    "/{run_id}/artifacts/{name}",
    summary="Download an artifact",
    response_class=Response,
    responses={
        200: {
            "description": "results.csv / trials.csv / steps.csv (text/csv), paths.png / "
            "cost.png (image/png), recording.mcap (MCAP, opens in Foxglove).",
            "content": {"text/csv": {}, "image/png": {}, "application/octet-stream": {}},
        },
        404: {"description": "No such run, or not (yet) this artifact.", "content": ERROR_JSON},
    },
)
def get_artifact(
    run_id: RunId,
    name: Annotated[ArtifactName, Path(description="The artifact's file name.")],
    held: Held,
) -> Response:
    disposition = {"Content-Disposition": f'attachment; filename="{run_id}-{name.value}"'}
    if name in (ArtifactName.RESULTS, ArtifactName.TRIALS):
        return Response(_table(held, run_id, name), media_type="text/csv", headers=disposition)
    _row(held, run_id)
    if _artifact_size(held, run_id, name) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run_id} has no {name.value}")
    return FileResponse(
        held.executor.run_dir(run_id) / name.value,
        media_type=MEDIA_TYPES[name],
        headers=disposition,
    )


# ---------------------------------------------------------------------- experiments

ExperimentId = Annotated[str, Path(description="The experiment's id.", min_length=1, max_length=64)]
NO_EXPERIMENT: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "No experiment with this id."}
}

#: The body of ``POST /experiments``: an ExperimentCreate, parsed as JSON on the event loop
#: and validated in the thread pool (:func:`_experiment_of`).
ExperimentBody = Annotated[
    dict[str, Any],
    Body(),
    WithJsonSchema({"$ref": "#/components/schemas/ExperimentCreate"}),
]

experiments_router = APIRouter(
    route_class=UniqueKeysRoute,
    prefix="/experiments",
    tags=["experiments"],
    dependencies=[Depends(require_token)],
    responses=UNAUTHORIZED,
)


@experiments_router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Submit an experiment: a grid of runs (Table I by name) through the services",
    responses={
        202: {"description": "Queued; Location names the experiment."},
        400: {"model": ErrorPublic, "description": "The body is not UTF-8 (or UTF-16/32) JSON."},
        429: {"model": ErrorPublic, "description": "Too many jobs or trial-steps queued."},
    },
)
async def create_experiment(
    body: ExperimentBody, held: Held, response: Response
) -> ExperimentPublic:
    # validated in the thread pool: making a grid's cells (each one validated as a run)
    # takes long enough to hold up every other request on the event loop
    run_id = await run_in_threadpool(lambda: held.executor.submit(_experiment_of(body)))
    response.headers["Location"] = f"/experiments/{run_id}"
    return experiment_public(held, _row(held, run_id, JobKind.EXPERIMENT))


def _experiment_of(body: dict[str, Any]) -> ExperimentCreate:
    """The experiment of a request body; a bad one raises what FastAPI raises for a body."""
    try:
        return ExperimentCreate.model_validate(body)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]
        raise RequestValidationError(errors) from None


@experiments_router.get("", summary="List experiments, newest first")
async def list_experiments(
    held: Held,
    limit: Annotated[int, Query(ge=1, le=1000, description="Experiments per page.")] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9, description="Experiments to skip.")] = 0,
) -> ExperimentsPublic:
    rows = held.store.page(JobKind.EXPERIMENT, limit, offset)
    items = [experiment_public(held, r) for r in rows]
    return ExperimentsPublic(experiments=items, count=len(items))


@experiments_router.get(
    "/{run_id}", summary="An experiment: state, progress, Table I", responses=NO_EXPERIMENT
)
async def get_experiment(run_id: ExperimentId, held: Held) -> ExperimentPublic:
    return experiment_public(held, _row(held, run_id, JobKind.EXPERIMENT))


@experiments_router.post(
    "/{run_id}/cancel",
    summary="Cancel an experiment: every batch stops at its next step; finished units stay",
    status_code=status.HTTP_202_ACCEPTED,
    responses={
        **NO_EXPERIMENT,
        409: {"model": ErrorPublic, "description": "The experiment has ended already."},
    },
)
async def cancel_experiment(run_id: ExperimentId, held: Held) -> ExperimentPublic:
    _row(held, run_id, JobKind.EXPERIMENT)
    held.executor.cancel(run_id)
    return experiment_public(held, _row(held, run_id, JobKind.EXPERIMENT))


@experiments_router.get(
    "/{run_id}/events",
    summary="Progress as server-sent events",
    response_class=EventStreamResponse,
    responses={
        200: {
            "description": "`event: progress` whenever the experiment advances (at most 10 a "
            "second), then one `event: end` with the whole experiment.",
            "content": {"text/event-stream": {"schema": {"type": "string"}}},
        },
        **NOT_FOUND_JSON,
    },
)
async def experiment_events(
    run_id: ExperimentId,
    held: Held,
    timeout_s: StreamTimeout = 3600.0,
) -> EventStreamResponse:
    _row(held, run_id, JobKind.EXPERIMENT)
    return progress_stream(held, run_id, lambda row: experiment_public(held, row), timeout_s)


@experiments_router.get(
    "/{run_id}/artifacts/{name}",
    summary="Download table1.csv, table1.md or a figure",
    response_class=Response,
    responses={
        200: {
            "description": "The files `cotransport table1` writes, once the experiment has "
            "finished.",
            "content": {"text/csv": {}, "text/markdown": {}, "image/png": {}},
        },
        404: {"description": "No such experiment, or not (yet) this file.", "content": ERROR_JSON},
    },
)
def get_experiment_artifact(
    run_id: ExperimentId,
    name: Annotated[ExperimentArtifact, Path(description="The file's name.")],
    held: Held,
) -> Response:
    row = _row(held, run_id, JobKind.EXPERIMENT)
    path = held.executor.run_dir(run_id) / name.value
    if row.state is not RunState.FINISHED or not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"experiment {run_id} has no {name.value}")
    disposition = {"Content-Disposition": f'attachment; filename="{run_id}-{name.value}"'}
    return FileResponse(path, media_type=MEDIA_TYPES[name], headers=disposition)


# ---------------------------------------------------------------------- workers

workers_router = APIRouter(
    prefix="/workers",
    tags=["workers"],
    dependencies=[Depends(require_token)],
    responses=UNAUTHORIZED,
)


@workers_router.get("", summary="The live pose-worker pool")
async def list_workers(held: Held) -> WorkersPublic:
    pool = held.pool
    workers = []
    for w in pool.live():
        s = pool.stats[w]
        workers.append(
            WorkerPublic(
                id=w, served=s.served, fallbacks=s.fallbacks, faults=s.faults,
                excluded=s.faulty or None, rate=s.rate, latency_ms=s.latency_s * 1e3,
            )
        )  # fmt: skip
    return WorkersPublic(
        workers=workers,
        count=len(workers),
        deadline_ms=pool.deadline_s * 1e3,
        impostor_replies=pool.impostors,
    )


# ---------------------------------------------------------------------- simulators

sims_router = APIRouter(
    prefix="/sims", tags=["sims"], dependencies=[Depends(require_token)], responses=UNAUTHORIZED
)


@sims_router.get("", summary="The live simulators an experiment's batches spread over")
async def list_sims(held: Held) -> SimsPublic:
    fleet = held.fleet
    sims = [
        SimPublic(id=sim_id, batches=s.batches, lost=s.lost, in_flight=s.in_flight, rate=s.rate())
        for sim_id in fleet.live()
        for s in [fleet.stats[sim_id]]
    ]
    return SimsPublic(sims=sims, count=len(sims), batches_in_flight=held.settings.batches_in_flight)


# ---------------------------------------------------------------------- docs

docs_router = APIRouter(dependencies=[Depends(require_token)], include_in_schema=False)


@docs_router.get("/openapi.json")
def openapi_document(request: Request) -> JSONResponse:
    return JSONResponse(request.app.openapi())


@docs_router.get("/docs")
def swagger_ui() -> HTMLResponse:
    return get_swagger_ui_html(openapi_url="/openapi.json", title="cotransport API")


# ---------------------------------------------------------------------- the page

#: The page at ``/`` (services/planner/page): static, no data of its own and no token; its
#: script reads everything through the endpoints above, with the token the operator gives it.
PAGE_DIR = FilePath(__file__).parent / "page"
PAGE_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/page.js": ("page.js", "text/javascript; charset=utf-8"),
    "/page.css": ("page.css", "text/css; charset=utf-8"),
}
#: The page runs its own script and style only, talks to this API only, in no frame.
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
    "img-src 'self' blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; "
    "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


def _static(body: bytes, media_type: str) -> Callable[[], Awaitable[Response]]:
    async def serve() -> Response:
        return Response(body, media_type=media_type, headers=PAGE_HEADERS)

    return serve


def page_router() -> APIRouter:
    """The page's files, read once when the app is made."""
    router = APIRouter(include_in_schema=False)
    for route, (name, media_type) in PAGE_FILES.items():
        router.add_api_route(
            route, _static((PAGE_DIR / name).read_bytes(), media_type), methods=["GET"]
        )
    return router


# ---------------------------------------------------------------------- the app


def _open(
    settings: ApiSettings, session: zenoh.Session, recording_session: zenoh.Session | None
) -> Services:
    contract = Contract()
    kinematics = FetchKinematics()
    pool = WorkerPool(
        session, contract, kinematics,
        deadline_s=settings.worker_deadline_s, local_choice=settings.local_choice,
    )  # fmt: skip
    fleet = SimFleet(session)
    store = RunStore(settings.db_path)
    executor = RunExecutor(
        session, contract, pool, kinematics, store, settings, fleet, recording_session
    )
    executor.start()
    return Services(settings, session, pool, fleet, store, executor, RunViews(), recording_session)


def _close(held: Services) -> None:
    """Within compose's 10 s grace period: the job in progress is cancelled at its next
    step (a run left ``interrupted``, an experiment ``queued``), then Zenoh closes."""

    def stop_jobs() -> None:
        held.executor.stop(timeout_s=STOP_JOBS_S)
        held.pool.close()
        held.fleet.close()

    def close_sessions() -> None:
        if held.recording_session is not None:
            held.recording_session.close()
        held.session.close()

    close_within(STOP_JOBS_S + 2.0, "planner API", stop_jobs, then=close_sessions)
    held.store.close()


def create_app(
    settings: ApiSettings,
    session: zenoh.Session,
    recording_session: zenoh.Session | None = None,
) -> FastAPI:
    """The API app on an open Zenoh session (and one for recordings, so that what is
    recorded never queues in front of a run's control frames; None: the first); it opens
    its database and starts its executor when it starts, and closes the sessions when it
    stops."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        held = await run_in_threadpool(_open, settings, session, recording_session)
        app.state.services = held
        try:
            yield
        finally:
            await run_in_threadpool(_close, held)

    app = FastAPI(
        title="cotransport planner API",
        version=cotransport_version,
        description="Runs and experiments of the disturbance-aware MPC with pose "
        "optimization, executed through the stack (sim or the Fetch bridge, predictor, "
        "pose workers). SI units, radians.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.settings = settings
    app.add_middleware(RequestGuard, allowed_hosts=settings.allowed_hosts)
    app.include_router(health_router)
    app.include_router(runs_router)
    app.include_router(experiments_router)
    app.include_router(workers_router)
    app.include_router(sims_router)
    app.include_router(docs_router)
    app.include_router(page_router())

    def _why(error: dict[str, Any]) -> str:
        # a body that is not JSON says why (the decoder's short message, never the input)
        if error["type"] == "json_invalid" and "error" in error.get("ctx", {}):
            return f"{error['msg']}: {str(error['ctx']['error'])[:200]}"
        return str(error["msg"])

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        # where and why only: the offending input may be huge, or NaN (not JSON)
        errors = [{"loc": list(e["loc"]), "msg": _why(e), "type": e["type"]} for e in exc.errors()]
        return JSONResponse({"detail": errors}, status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(UnknownRunError)
    async def not_found(request: Request, exc: UnknownRunError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_404_NOT_FOUND)

    @app.exception_handler(RunConflictError)
    async def conflict(request: Request, exc: RunConflictError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(QueueFullError)
    async def queue_full(request: Request, exc: QueueFullError) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc)}, status.HTTP_429_TOO_MANY_REQUESTS, headers={"Retry-After": "10"}
        )

    return app
