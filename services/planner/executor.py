"""Runs submitted over HTTP, executed in the background through the stack, one at a time.

A run is an experiment: every algorithm × trial goes through
:func:`~.runs.execute_run` in turn on the pose-worker pool, on the simulator or on the
Fetch bridge (same keys). Results go to the :class:`~.store.RunStore` as each trial ends;
progress comes from the planner's own step events on ``cotransport/<robot>/events``;
the robot's states and the human's poses of each trial are kept for the artifacts
(tracked paths, accumulated cost). A run with ``recording`` writes every key of its robot
to MCAP while it executes.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from cotransport.errors import CotransportError
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.planning import Variant
from cotransport.runtime.pool import WorkerPool
from cotransport.runtime.recording import SessionRecorder, recover_messages, repair
from cotransport.wire import keys
from cotransport.wire.messages import BadMessage, Contract

from . import artifacts
from .models import ArtifactName, RunCreate, RunState, Target
from .runs import RunResult, TrialRun, execute_run
from .settings import ApiSettings
from .store import RunRow, RunStore, TrialRow

log = logging.getLogger("cotransport.planner.executor")

#: A recording stays open this long after the last trial: the messages that trial set off
#: (the predictor's horizon for the last observation) are still on their way.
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
    def __init__(self, limit: int) -> None:
        self.limit = limit
        super().__init__(f"{limit} runs are queued already; try again later")


@dataclass
class LiveRun:
    """What changes while a run is queued or running (kept in memory, not in SQLite)."""

    state: RunState
    steps_done: int = 0
    trials_done: int = 0
    algorithm: Variant | None = None
    trial: int | None = None
    version: int = 0
    cancel: threading.Event = field(default_factory=threading.Event)


@dataclass
class TrialTrace:
    """The messages of one trial by step: robot states and human observations."""

    states: dict[int, dict[str, Any]] = field(default_factory=dict)
    humans: dict[int, dict[str, Any]] = field(default_factory=dict)


class Tracer:
    """Subscribes to a robot's state, human and event keys while a run executes: keeps each
    trial's messages (for the artifacts) and reports step events (for progress)."""

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        robot: str,
        run_prefix: str,
        on_step: Callable[[str, int], None],
    ) -> None:
        self.contract = contract
        self.robot = robot
        self.prefix = run_prefix
        self.on_step = on_step
        self.traces: dict[str, TrialTrace] = {}
        self._arrived = threading.Condition()
        self._subscribers = [
            session.declare_subscriber(keys.state(robot), self._handler("robot_state")),
            session.declare_subscriber(keys.human(robot), self._handler("human_observation")),
            session.declare_subscriber(keys.events(robot), self._handler("run_event")),
        ]

    def _handler(self, kind: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = self.contract.decode(kind, sample.payload.to_bytes())
            except BadMessage:
                return  # counted by the contract; the run's own Mailbox logs it
            run_id = message["run_id"]
            if not run_id.startswith(self.prefix) or message["robot"] != self.robot:
                return
            if kind == "run_event":
                if message["kind"] == "step":
                    self.on_step(run_id, message["step"])
                return
            with self._arrived:
                trace = self.traces.setdefault(run_id, TrialTrace())
                box = trace.states if kind == "robot_state" else trace.humans
                box.setdefault(message["step"], message)  # a resent message is the same
                self._arrived.notify_all()

        return on_sample

    def pop(self, trial_run_id: str, n_points: int, timeout_s: float = 1.0) -> TrialTrace:
        """The trial's messages, once all ``n_points`` states and observations are in (this
        subscriber may hear the last ones a moment after the run's own), or at the timeout."""
        end = time.monotonic() + timeout_s
        with self._arrived:
            while True:
                trace = self.traces.get(trial_run_id, TrialTrace())
                complete = len(trace.states) >= n_points and len(trace.humans) >= n_points
                if complete or time.monotonic() >= end:
                    return self.traces.pop(trial_run_id, trace)
                self._arrived.wait(max(0.0, end - time.monotonic()))

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


class RunExecutor:
    """The queue of runs and the thread that executes them, one at a time."""

    def __init__(
        self,
        session: zenoh.Session,
        contract: Contract,
        pool: WorkerPool,
        kinematics: FetchKinematics,
        store: RunStore,
        settings: ApiSettings,
    ) -> None:
        self.session = session
        self.contract = contract
        self.pool = pool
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
        """Mark runs a stopped API left running as interrupted, queue the queued ones."""
        for run_id in self.store.interrupt_running():
            log.warning("run %s was running when the API stopped: interrupted", run_id)
            self._repair_recording(run_id)
        for run_id in self.store.queued():
            self._live[run_id] = LiveRun(RunState.QUEUED)
            self._queue.put(run_id)
        self._thread.start()

    def stop(self, timeout_s: float = 60.0) -> None:
        """Stop after the trial in progress is cancelled; it is left ``interrupted``."""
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

    def robot_of(self, config: RunCreate) -> str:
        if config.target is Target.FETCH:
            return self.settings.fetch_robot
        return self.settings.sim_robot

    def submit(self, config: RunCreate) -> str:
        with self._lock:
            queued = sum(r.state is RunState.QUEUED for r in self._live.values())
            if queued >= self.settings.max_queued_runs:
                raise QueueFullError(self.settings.max_queued_runs)
            run_id = uuid.uuid4().hex[:16]
            self.store.insert(run_id, self.robot_of(config), config)
            self._live[run_id] = LiveRun(RunState.QUEUED)
        self._queue.put(run_id)
        log.info("run %s queued: %s", run_id, config.model_dump_json())
        return run_id

    def cancel(self, run_id: str) -> RunState:
        """Cancel a queued run at once, a running one at its next control step."""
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
        """A copy of the in-memory state of a queued or running run."""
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
                self._execute(row, live)
            except Exception:  # a bug must fail one run, not the executor
                log.exception("run %s: unexpected error", run_id)
                self.store.finish(run_id, RunState.FAILED, live.steps_done, "internal error")
            finally:
                self.running = None
                with self._lock:
                    self._live.pop(run_id, None)

    def _execute(self, row: RunRow, live: LiveRun) -> None:
        config, run_id, robot = row.config, row.id, row.robot
        spec = config.spec()
        weights = spec.weights()
        out = self.run_dir(run_id)
        out.mkdir(parents=True, exist_ok=True)
        recorder = None
        if config.recording:
            recorder = SessionRecorder(
                self.session,
                f"{keys.PREFIX}/{robot}/**",
                out / ArtifactName.RECORDING.value,
                self.contract,
            )
        steps_per_trial = config.points() - 1
        current = [""]
        base = [0]

        def on_step(trial_run_id: str, step: int) -> None:
            if trial_run_id != current[0]:
                return
            with self._lock:
                done = base[0] + step + 1
                if done > live.steps_done:
                    live.steps_done = done
                    live.version += 1

        tracer = Tracer(self.session, self.contract, robot, f"{run_id}.", on_step)
        finished: list[tuple[str, int, RunResult, TrialTrace]] = []
        state, error = RunState.FINISHED, None
        try:
            for algorithm in config.algorithms:
                for trial in range(config.trials):
                    trial_run_id = f"{run_id}.{algorithm.value}.{trial}"
                    with self._lock:
                        current[0] = trial_run_id
                        base[0] = live.trials_done * steps_per_trial
                        live.algorithm, live.trial = algorithm, trial
                        live.version += 1
                    trial_run = TrialRun(spec, algorithm, trial, robot, trial_run_id)
                    result = execute_run(
                        self.session, self.contract, trial_run, self.pool, self.kinematics,
                        message_timeout_s=self.settings.message_timeout_s,
                        setup_timeout_s=self.settings.setup_timeout_s,
                        cancel=live.cancel, sources=lambda: self.pool.last_sources,
                    )  # fmt: skip
                    with self._lock:
                        live.trials_done += 1
                        live.steps_done = live.trials_done * steps_per_trial
                        live.version += 1
                    self.store.add_trial(
                        run_id,
                        TrialRow(
                            algorithm.value, trial, result.cost_total, result.tracking,
                            result.input, result.pose, result.steps, result.deadline_misses,
                        ),
                        live.steps_done,
                    )  # fmt: skip
                    trace = tracer.pop(trial_run_id, config.points())
                    finished.append((algorithm.value, trial, result, trace))
        except CotransportError as exc:  # RunError, or a setup the planner refused
            if live.cancel.is_set():
                state = RunState.INTERRUPTED if self._stopping.is_set() else RunState.CANCELLED
            else:
                state, error = RunState.FAILED, str(exc)
            log.warning("run %s %s: %s", run_id, state.value, exc)
        finally:
            tracer.close()
            if recorder is not None:
                time.sleep(RECORDING_LINGER_S)
                recorder.close()
        try:
            artifacts.write_trial_artifacts(out, config, weights, self.kinematics, finished)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("run %s: artifacts not written: %s", run_id, exc)
        self.store.finish(run_id, state, live.steps_done, error)
        log.info("run %s %s (%d trials)", run_id, state.value, live.trials_done)
