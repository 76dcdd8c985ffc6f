"""Runs and experiments submitted over HTTP, executed in the background through the stack.

One job at a time, in submission order:

* a **run** (``POST /runs``) is one batch: every algorithm × trial as a lane of one
  lockstep batch on the simulator (on the Fetch bridge, the real robot, one lane after the
  other). Its trials go to the :class:`~.store.RunStore` when the batch ends; its artifacts
  come from the batch's result.
* an **experiment** (``POST /experiments``) is a grid of runs, the Table I sweep through
  the services: each cell's lanes go in batches of at most ``lanes_per_batch``, and each
  live simulator runs ``batches_in_flight`` of them at once on robot namespaces of its own
  (:mod:`~cotransport.runtime.fleet`), so that one batch plans while the pose workers
  score another's candidates, and every simulator added takes its share. A batch writes the same
  unit files as ``cotransport table1`` (``units/*.npz``) as it ends; the report
  (``table1.csv``, ``table1.md``, the figures) is the same code's. An experiment cut off by
  a stop of the API resumes from its units when the API starts again.

A run with ``recording`` writes every key of its robot to MCAP while it executes, from a
Zenoh session of its own (``recording_session``): a burst on a recorded key waits in that
session's intake, never in front of the run's control frames.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import queue
import shutil
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from cotransport.apps import report
from cotransport.apps.experiments import (
    Sweep,
    load_units,
    prepare,
    summarize,
    unit_arrays,
    unit_done,
    unit_name,
    write_unit,
)
from cotransport.errors import CotransportError
from cotransport.numerics.closed_loop import ClosedLoopResult
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Plan, Scorer, Variant
from cotransport.numerics.trajectories import DT_S
from cotransport.runtime.fleet import SimFleet
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.recording import (
    RecordingError,
    SessionRecorder,
    recover_messages,
    repair,
)
from cotransport.runtime.remote import (
    Cancel,
    Lane,
    RunCancelledError,
    RunError,
    lanes_of,
    run_batch,
    wire_run_id,
)
from cotransport.spec import MAX_LANE_POINTS, Cell, Clock, RunSpec
from cotransport.wire import keys
from cotransport.wire.messages import Contract

from . import artifacts
from .models import (
    ArtifactName,
    ExperimentCreate,
    JobKind,
    RunCreate,
    RunState,
    Target,
    TrialPublic,
)
from .settings import ApiSettings
from .store import RunRow, RunStore

log = logging.getLogger("cotransport.planner.executor")

#: Table I's rows of a finished experiment, exactly (table1.csv rounds them).
TABLE_JSON = "table1.json"
#: A recording stays open this long after the last step: the messages it set off (the
#: predictor's horizon for the last observation) are still on their way.
RECORDING_LINGER_S = 0.5


class UnknownRunError(CotransportError):
    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        super().__init__(f"no run {run_id!r}")


class RunConflictError(CotransportError):
    """The run is in a state that does not allow the request (cancel a finished run)."""

    def __init__(self, run_id: str, state: RunState, action: str) -> None:
        self.run_id = run_id
        self.state = state
        super().__init__(f"run {run_id} is {state.value}: cannot {action} it")


class QueueFullError(CotransportError):
    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}; try again later")


@dataclass
class LiveRun:
    """What changes while a job is queued or running (kept in memory, not in SQLite)."""

    state: RunState
    steps_done: int = 0
    trials_done: int = 0
    algorithm: Variant | None = None
    trial: int | None = None
    version: int = 0
    cancel: threading.Event = field(default_factory=threading.Event)

    def add_steps(self, lock: threading.Lock, steps: int) -> None:
        with lock:
            self.steps_done += steps
            self.version += 1


@dataclass(frozen=True)
class BatchOfCell:
    """The lanes of one experiment cell that run as one batch: every algorithm × trials."""

    cell: Cell
    trials: range

    def lanes(self) -> list[Lane]:
        return lanes_of(self.cell.spec, self.trials)


class RunExecutor:
    """The queue of jobs and the thread that executes them, one at a time."""

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        pool: WorkerPool,
        kinematics: FetchKinematics,
        store: RunStore,
        settings: ApiSettings,
        fleet: SimFleet,
        recording_session: zenoh.Session | None = None,
    ) -> None:
        self.session = session
        self.recording_session = recording_session or session
        self.contract = contract
        self.pool = pool
        self.fleet = fleet
        self.kinematics = kinematics
        self.store = store
        self.settings = settings
        self._live: dict[str, LiveRun] = {}
        self._lock = threading.Lock()
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="run-executor", daemon=True)
        self.running: str | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Runs a stopped API left running become interrupted (their recordings repaired);
        experiments it left running resume from their units; queued jobs stay queued."""
        for run_id in self.store.interrupt_running():
            log.warning("run %s was running when the API stopped: interrupted", run_id)
            self._repair_recording(run_id)
        for run_id in self.store.resumable():
            self._live[run_id] = LiveRun(RunState.QUEUED)
            self._queue.put(run_id)
        self._thread.start()

    def stop(self, timeout_s: float = 60.0) -> None:
        """Stop after the job in progress is cancelled at its next step: a run is left
        ``interrupted``, an experiment ``queued`` (it resumes at the next start)."""
        self._stopping.set()
        with self._lock:
            for live in self._live.values():
                if live.state is RunState.RUNNING:
                    live.cancel.set()
        self._queue.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def run_dir(self, run_id: str) -> Path:
        return self.settings.artifacts_dir / run_id

    def _repair_recording(self, run_id: str) -> None:
        path = self.run_dir(run_id) / ArtifactName.RECORDING.value
        if not path.exists():
            return
        try:
            if recover_messages(path).complete:
                return
            fixed = path.with_suffix(".repaired")
            count = repair(path, fixed)
            fixed.replace(path)
            log.info("run %s: recording repaired, %d messages kept", run_id, count)
        except OSError as exc:
            log.warning("run %s: recording not repaired: %s", run_id, exc)

    # ------------------------------------------------------------------ requests

    def robot_of(self, config: RunCreate | ExperimentCreate) -> str:
        if isinstance(config, RunCreate) and config.target is Target.FETCH:
            return self.settings.fetch_robot
        return self.settings.sim_robot

    def submit(self, config: RunCreate | ExperimentCreate) -> str:
        kind = JobKind.EXPERIMENT if isinstance(config, ExperimentCreate) else JobKind.RUN
        with self._lock:
            queued = [r for r in self._live.values() if r.state is RunState.QUEUED]
            if len(queued) >= self.settings.max_queued_runs:
                raise QueueFullError(f"{self.settings.max_queued_runs} jobs are queued already")
            pending = sum(self._steps_left(i) for i in self._live)
            if pending + config.steps_total() > self.settings.max_queued_steps:
                raise QueueFullError(
                    f"{config.steps_total()} trial-steps do not fit in the queue "
                    f"({pending} queued or running of {self.settings.max_queued_steps})"
                )
            run_id = uuid.uuid4().hex[:16]
            self.store.insert(run_id, kind, self.robot_of(config), config)
            self._live[run_id] = LiveRun(RunState.QUEUED)
        self._queue.put(run_id)
        log.info("%s %s queued: %s", kind.value, run_id, config.model_dump_json())
        return run_id

    def _steps_left(self, run_id: str) -> int:
        row = self.store.get(run_id)
        live = self._live.get(run_id)
        if row is None or live is None:
            return 0
        return max(0, row.config.steps_total() - live.steps_done)

    def cancel(self, run_id: str) -> RunState:
        """Cancel a queued job at once, a running one at its next control step."""
        with self._lock:
            live = self._live.get(run_id)
            if live is not None and live.state is RunState.RUNNING:
                live.cancel.set()
                live.version += 1
                return RunState.RUNNING
            if self.store.cancel_queued(run_id):
                self._live.pop(run_id, None)
                return RunState.CANCELLED
        row = self.store.get(run_id)
        if row is None:
            raise UnknownRunError(run_id)
        raise RunConflictError(run_id, row.state, "cancel")

    def live(self, run_id: str) -> LiveRun | None:
        """A copy of the in-memory state of a queued or running job."""
        with self._lock:
            live = self._live.get(run_id)
            return dataclasses.replace(live) if live is not None else None

    def queued_count(self) -> int:
        with self._lock:
            return sum(r.state is RunState.QUEUED for r in self._live.values())

    # ------------------------------------------------------------------ execution

    def _loop(self) -> None:
        while not self._stopping.is_set():
            run_id = self._queue.get()
            if run_id is None or self._stopping.is_set():
                return
            row = self.store.get(run_id)
            with self._lock:  # a cancel sees it queued or running, never in between
                if row is None or not self.store.mark_running(run_id):
                    continue  # cancelled while queued
                live = self._live.setdefault(run_id, LiveRun(RunState.QUEUED))
                live.state = RunState.RUNNING
                live.version += 1
            self.running = run_id
            try:
                if isinstance(row.config, ExperimentCreate):
                    self._execute_experiment(row, row.config, live)
                else:
                    self._execute_run(row, row.config, live)
            except Exception:  # a bug must fail one job, not the executor
                log.exception("%s: unexpected error", run_id)
                self.store.finish(run_id, RunState.FAILED, live.steps_done, "internal error")
            finally:
                self.running = None
                with self._lock:
                    self._live.pop(run_id, None)

    def scorer_for(self, spec: RunSpec) -> Scorer:
        """The pool as a run on ``spec``'s clock uses it: a realtime step waits for the
        workers within τ, a lockstep one as long as a small host needs."""
        return self.pool if spec.clock is Clock.REALTIME else self.pool.lockstep

    def _progress(self, live: LiveRun, lanes: int) -> Callable[[int, list[Plan]], None]:
        """A batch's step callback: ``lanes`` more control steps done."""

        def step_done(step: int, plans: list[Plan]) -> None:
            live.add_steps(self._lock, lanes)

        return step_done

    def _ended(self, exc: CotransportError | None) -> tuple[RunState, str | None]:
        """The state a job ends in, and why it failed. A job the API's stop cut off is
        interrupted, whatever broke on the way; one cancelled by its client is cancelled;
        any other error (a service that died, say) is a failure with its reason."""
        if exc is None:
            return RunState.FINISHED, None
        if self._stopping.is_set():
            return RunState.INTERRUPTED, None
        if isinstance(exc, RunCancelledError):
            return RunState.CANCELLED, None
        return RunState.FAILED, str(exc)

    def _execute_run(self, row: RunRow, config: RunCreate, live: LiveRun) -> None:
        run_id, robot, spec = row.id, row.robot, config.spec()
        out = self.run_dir(run_id)
        out.mkdir(parents=True, exist_ok=True)
        recorder = None
        if config.recording:
            recorder = SessionRecorder(
                self.recording_session,
                f"{keys.PREFIX}/{robot}/**",
                out / ArtifactName.RECORDING.value,
                self.contract,
            )
        lanes = lanes_of(spec)
        # the simulator runs every lane at once; the real robot is one robot
        batches = [[lane] for lane in lanes] if config.target is Target.FETCH else [lanes]
        finished: list[tuple[list[Lane], ClosedLoopResult]] = []
        failure: CotransportError | None = None
        rejected: Counter[tuple[str, str]] = Counter()  # of every batch, by kind and why
        try:
            for i, batch in enumerate(batches):
                with self._lock:
                    one = batch[0] if len(batch) == 1 else None
                    live.algorithm = one.variant if one else None
                    live.trial = one.trial if one else None
                    live.version += 1
                result = run_batch(
                    self.session, self.contract, spec, batch, robot, wire_run_id(run_id, i),
                    self.scorer_for(spec), self.kinematics,
                    message_timeout_s=self.settings.message_timeout_s,
                    setup_timeout_s=self.settings.setup_timeout_s, cancel=live.cancel,
                    on_step=self._progress(live, len(batch)),
                )  # fmt: skip
                count_rejected(rejected, result.rejected or {})
                misses = result.deadline_misses(DT_S)
                rows = [
                    TrialPublic(
                        algorithm=lane.variant, trial=lane.trial, **result.totals(j),
                        steps=len(result.plan_seconds), deadline_misses=misses,
                    )
                    for j, lane in enumerate(batch)
                ]  # fmt: skip
                with self._lock:
                    live.trials_done += len(batch)
                    live.version += 1
                self.store.add_trials(run_id, rows, live.steps_done)
                finished.append((batch, result))
        except CotransportError as exc:  # RunError, or a setup the planner refused
            failure = exc
            count_rejected(rejected, getattr(exc, "rejected", {}))
            log.warning("run %s: %s", run_id, exc)
        finally:
            lost = None
            if recorder is not None:
                time.sleep(RECORDING_LINGER_S)
                try:
                    recorder.close()
                    if recorder.dropped:
                        lost = f"recording incomplete: {recorder.dropped} samples left out"
                except RecordingError as exc:  # the trials stand; the record says what is lost
                    lost = f"recording not written: {exc}"
                if lost:
                    log.warning("run %s: %s", run_id, lost)
        try:
            artifacts.write_trial_artifacts(out, config, self.kinematics, finished)
        except (OSError, ValueError) as exc:
            log.warning("run %s: artifacts not written: %s", run_id, exc)
        state, error = self._ended(failure)
        error = error or lost
        by_kind: dict[str, dict[str, int]] = {}
        for (kind, why), count in sorted(rejected.items()):
            by_kind.setdefault(kind, {})[why] = count
        self.store.finish(run_id, state, live.steps_done, error, by_kind)
        log.info("run %s %s (%d trials)", run_id, state.value, live.trials_done)

    # ------------------------------------------------------------------ experiments

    def _execute_experiment(self, row: RunRow, config: ExperimentCreate, live: LiveRun) -> None:
        run_id, settings = row.id, self.settings
        sweep = Sweep(config, chunk=artifacts.EXPERIMENT_CHUNK)
        out = self.run_dir(run_id)
        units_dir = prepare(out, sweep)
        # a batch is one setup: at most MAX_LANE_POINTS lanes × points
        lanes_per_batch = min(settings.lanes_per_batch, MAX_LANE_POINTS // config.run.points())
        batches = experiment_batches(sweep, lanes_per_batch)
        reused = self._reuse_units(run_id, sweep, units_dir)
        if reused:
            log.info("experiment %s: %d units kept from earlier submissions", run_id, reused)
        steps = config.run.points() - 1
        todo = []
        for batch in batches:
            paths = unit_paths(sweep, batch, units_dir)
            if all([unit_done(p) for p in paths.values()]):  # every one checked
                live.add_steps(self._lock, len(batch.lanes()) * steps)  # done before a restart
            else:
                todo.append(batch)
        log.info(
            "experiment %s: %d batches of at most %d lanes, %d to run, %d at once on each of "
            "the simulators (%s now)",
            run_id, len(batches), lanes_per_batch, len(todo), settings.batches_in_flight,
            ", ".join(self.fleet.live()) or "none yet",
        )  # fmt: skip

        def run_one(batch: BatchOfCell, robot: str, stop: Cancel) -> int:
            started, lanes = time.perf_counter(), len(batch.lanes())
            done = 0

            def step_done(step: int, plans: list[Plan]) -> None:
                nonlocal done
                done += lanes
                live.add_steps(self._lock, lanes)

            try:
                result = run_batch(
                    self.session, self.contract, batch.cell.spec, batch.lanes(), robot,
                    wire_run_id(run_id, batch.cell.key, batch.trials.start),
                    self.scorer_for(batch.cell.spec), self.kinematics,
                    message_timeout_s=settings.message_timeout_s,
                    setup_timeout_s=settings.setup_timeout_s, cancel=stop, on_step=step_done,
                )  # fmt: skip
            except CotransportError:
                live.add_steps(self._lock, -done)  # not done: it may run again elsewhere
                raise
            write_units(sweep, batch, result, time.perf_counter() - started, units_dir)
            with self._lock:
                live.trials_done += lanes
                live.version += 1
            return int(result.step_cost.size)

        failure: CotransportError | None = None
        try:
            self.fleet.spread(
                todo, settings.batches_in_flight, run_one, live.cancel, settings.setup_timeout_s
            )
        except CotransportError as exc:
            failure = exc
        if failure is None:
            try:
                units = load_units([units_dir / f"{unit_name(*u)}.npz" for u in sweep.units()])
                rows = summarize(sweep, units)
                (out / TABLE_JSON).write_text(json.dumps(rows))
                report.write_csv(out / "table1.csv", rows)
                seconds = (time.time_ns() - (row.started_ns or time.time_ns())) / 1e9
                report.write_markdown(out / "table1.md", sweep, rows, seconds, units)
                report.figure_paths(out, sweep, units)
                report.figure_accumulated_cost(out, sweep, units)
            except (OSError, ValueError, KeyError, CotransportError) as exc:
                failure = RunError(f"report not written: {exc}")
        state, error = self._ended(failure)
        if state is RunState.INTERRUPTED:
            state = RunState.QUEUED  # its units are kept: it resumes at the next start
        self.store.finish(run_id, state, live.steps_done, error)
        log.info("experiment %s %s", run_id, state.value)

    def _reuse_units(self, run_id: str, sweep: Sweep, units_dir: Path) -> int:
        """Link the finished units of earlier experiments of the same configuration (one
        cancelled and submitted again, say) into this one's; returns how many."""
        reused = 0
        for earlier in self.store.same_config(run_id):
            theirs = self.run_dir(earlier) / "units"
            for cell, algorithm, trials in sweep.units():
                name = f"{unit_name(cell, algorithm, trials)}.npz"
                if unit_done(units_dir / name) or not unit_done(theirs / name):
                    continue
                partial = units_dir / f"{name}.tmp"
                try:
                    os.link(theirs / name, partial)  # unit files are never written in place
                except OSError:
                    shutil.copyfile(theirs / name, partial)
                partial.replace(units_dir / name)
                reused += 1
        return reused


def count_rejected(counts: Counter[tuple[str, str]], rejected: dict[str, dict[str, int]]) -> None:
    """Add a batch's refused frames (by kind, then why) to ``counts``."""
    for kind, reasons in rejected.items():
        for why, count in reasons.items():
            counts[(kind, why)] += count


def experiment_batches(sweep: Sweep, lanes_per_batch: int) -> list[BatchOfCell]:
    """Each cell's trials in ranges of whole units, every algorithm × at most
    ``lanes_per_batch`` lanes per batch."""
    chunks = sweep.chunks()
    per_batch = max(1, lanes_per_batch // (len(sweep.run.algorithms) * len(chunks[0])))
    out = []
    for cell in sweep.cells:
        for i in range(0, len(chunks), per_batch):
            group = chunks[i : i + per_batch]
            out.append(BatchOfCell(cell, range(group[0].start, group[-1].stop)))
    return out


def unit_paths(
    sweep: Sweep, batch: BatchOfCell, units_dir: Path
) -> dict[tuple[Variant, range], Path]:
    """The unit files a batch writes: one per algorithm and chunk of its trials."""
    return {
        (algorithm, chunk): units_dir / f"{unit_name(batch.cell, algorithm, chunk)}.npz"
        for algorithm in sweep.run.algorithms
        for chunk in sweep.chunks()
        if batch.trials.start <= chunk.start and chunk.stop <= batch.trials.stop
    }


def write_units(
    sweep: Sweep, batch: BatchOfCell, result: ClosedLoopResult, seconds: float, units_dir: Path
) -> None:
    """Split a batch's result into the in-process sweep's unit files (atomically each)."""
    lanes = batch.lanes()
    for (algorithm, chunk), path in unit_paths(sweep, batch, units_dir).items():
        rows = np.array(
            [i for i, lane in enumerate(lanes) if lane.variant is algorithm and lane.trial in chunk]
        )
        write_unit(path, unit_arrays(batch.cell, result, rows, chunk, seconds))
