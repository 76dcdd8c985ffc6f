"""Runs and their trials in SQLite: what survives a restart of the API.

A run's row is written when it is submitted and when its state changes; each trial's
result is written the moment the trial ends, so a crash loses at most the trial in
progress. Live step counts stay in memory (one write per control step would cost more
than it keeps). On open, a run found ``running`` was cut off by a stop of the API: it is
marked ``interrupted``. Queued runs stay queued and are executed again.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cotransport.spec import VALIDATED

from .models import ExperimentCreate, JobKind, RunCreate, RunState, TrialPublic

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    kind TEXT NOT NULL DEFAULT 'run',
    state TEXT NOT NULL,
    robot TEXT NOT NULL,
    config TEXT NOT NULL,
    created_ns INTEGER NOT NULL,
    started_ns INTEGER,
    finished_ns INTEGER,
    steps_done INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    rejected TEXT
);
CREATE INDEX IF NOT EXISTS runs_by_seq ON runs (seq);
CREATE TABLE IF NOT EXISTS trials (
    run_id TEXT NOT NULL REFERENCES runs (id),
    algorithm TEXT NOT NULL,
    trial INTEGER NOT NULL,
    cost_total REAL NOT NULL,
    tracking REAL NOT NULL,
    input REAL NOT NULL,
    pose REAL NOT NULL,
    steps INTEGER NOT NULL,
    deadline_misses INTEGER NOT NULL,
    cost_total_executed REAL,
    input_executed REAL,
    ee_error_max REAL,
    saturated_fraction REAL,
    PRIMARY KEY (run_id, algorithm, trial)
);
"""


#: A trial's columns, in the order of TrialPublic's fields.
TRIAL_COLUMNS = ", ".join(TrialPublic.model_fields)


@dataclass(frozen=True)
class RunRow:
    id: str
    kind: JobKind
    state: RunState
    robot: str
    config: RunCreate | ExperimentCreate
    created_ns: int
    started_ns: int | None
    finished_ns: int | None
    steps_done: int
    error: str | None
    rejected: dict[str, dict[str, int]] | None = None  # refused frames, by kind and why


class RunStore:
    """The SQLite database of runs; one connection, serialized by a lock (thread-safe)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL: durable at checkpoints, fast
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(SCHEMA)
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(runs)")}
        if "kind" not in columns:  # a database of a release without experiments
            self._db.execute("ALTER TABLE runs ADD COLUMN kind TEXT NOT NULL DEFAULT 'run'")
        if "rejected" not in columns:  # one of a release that did not count them
            self._db.execute("ALTER TABLE runs ADD COLUMN rejected TEXT")
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(trials)")}
        if "cost_total_executed" not in columns:  # one of a release with one accounting
            self._db.execute("ALTER TABLE trials ADD COLUMN cost_total_executed REAL")
            self._db.execute("ALTER TABLE trials ADD COLUMN input_executed REAL")
        if "ee_error_max" not in columns:  # one of a release without the failures
            self._db.execute("ALTER TABLE trials ADD COLUMN ee_error_max REAL")
            self._db.execute("ALTER TABLE trials ADD COLUMN saturated_fraction REAL")

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _query(self, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ writes

    def insert(
        self, run_id: str, kind: JobKind, robot: str, config: RunCreate | ExperimentCreate
    ) -> None:
        with self._transaction() as db:
            (seq,) = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM runs").fetchone()
            db.execute(
                "INSERT INTO runs (id, seq, kind, state, robot, config, created_ns) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    seq,
                    kind.value,
                    RunState.QUEUED.value,
                    robot,
                    config.model_dump_json(),
                    time.time_ns(),
                ),
            )

    def mark_running(self, run_id: str) -> bool:
        """queued -> running; False if the run is no longer queued (cancelled meanwhile). A
        resumed experiment keeps the time it first started."""
        with self._transaction() as db:
            changed = db.execute(
                "UPDATE runs SET state = ?, started_ns = COALESCE(started_ns, ?) "
                "WHERE id = ? AND state = ?",
                (RunState.RUNNING.value, time.time_ns(), run_id, RunState.QUEUED.value),
            ).rowcount
        return bool(changed)

    def finish(
        self,
        run_id: str,
        state: RunState,
        steps_done: int,
        error: str | None = None,
        rejected: dict[str, dict[str, int]] | None = None,
    ) -> None:
        counted = json.dumps(rejected) if rejected is not None else None
        with self._transaction() as db:
            db.execute(
                "UPDATE runs SET state = ?, finished_ns = ?, steps_done = ?, error = ?, "
                "rejected = ? WHERE id = ?",
                (state.value, time.time_ns(), steps_done, error, counted, run_id),
            )

    def cancel_queued(self, run_id: str) -> bool:
        """queued -> cancelled; False if it was not queued."""
        with self._transaction() as db:
            changed = db.execute(
                "UPDATE runs SET state = ?, finished_ns = ? WHERE id = ? AND state = ?",
                (RunState.CANCELLED.value, time.time_ns(), run_id, RunState.QUEUED.value),
            ).rowcount
        return bool(changed)

    def add_trials(self, run_id: str, rows: list[TrialPublic], steps_done: int) -> None:
        with self._transaction() as db:
            db.executemany(
                f"INSERT OR REPLACE INTO trials (run_id, {TRIAL_COLUMNS}) "
                f"VALUES (?, {', '.join('?' * len(TrialPublic.model_fields))})",
                [
                    (
                        run_id, row.algorithm.value, row.trial, row.cost_total,
                        row.cost_total_executed, row.tracking, row.input, row.input_executed,
                        row.pose, row.steps, row.deadline_misses, row.ee_error_max,
                        row.saturated_fraction,
                    )
                    for row in rows
                ],
            )  # fmt: skip
            db.execute("UPDATE runs SET steps_done = ? WHERE id = ?", (steps_done, run_id))

    def interrupt_running(self) -> list[str]:
        """Mark every run left ``running`` (by a stop of the API) ``interrupted``; an
        experiment left running is queued again (it resumes from its units)."""
        running, run = RunState.RUNNING.value, JobKind.RUN.value
        with self._transaction() as db:
            ids = [
                r[0]
                for r in db.execute(
                    "SELECT id FROM runs WHERE state = ? AND kind = ?", (running, run)
                )
            ]
            db.execute(
                "UPDATE runs SET state = ?, finished_ns = ? WHERE state = ? AND kind = ?",
                (RunState.INTERRUPTED.value, time.time_ns(), running, run),
            )
            db.execute(
                "UPDATE runs SET state = ? WHERE state = ?", (RunState.QUEUED.value, running)
            )
        return ids

    # ------------------------------------------------------------------ reads

    _COLUMNS = (
        "id, kind, state, robot, config, created_ns, started_ns, finished_ns, steps_done, "
        "error, rejected"
    )

    @staticmethod
    def _run(row: tuple[Any, ...]) -> RunRow:
        kind = JobKind(row[1])
        model = ExperimentCreate if kind is JobKind.EXPERIMENT else RunCreate
        # validated when submitted: an experiment's cells are not made again on every read
        config = model.model_validate(json.loads(row[4]), context={VALIDATED: True})
        created_ns, started_ns, finished_ns, steps_done, error, rejected = row[5:]
        return RunRow(
            row[0], kind, RunState(row[2]), row[3], config, created_ns, started_ns,
            finished_ns, steps_done, error, json.loads(rejected) if rejected else None,
        )  # fmt: skip

    def get(self, run_id: str) -> RunRow | None:
        rows = self._query(f"SELECT {self._COLUMNS} FROM runs WHERE id = ?", (run_id,))
        return self._run(rows[0]) if rows else None

    def page(
        self,
        kind: JobKind,
        limit: int = 100,
        offset: int = 0,
        state: RunState | None = None,
    ) -> list[RunRow]:
        """Jobs of a kind, newest first (optionally in one state)."""
        where, args = "kind = ?", [kind.value]
        if state is not None:
            where, args = where + " AND state = ?", [*args, state.value]
        rows = self._query(
            f"SELECT {self._COLUMNS} FROM runs WHERE {where} ORDER BY seq DESC LIMIT ? OFFSET ?",
            (*args, limit, offset),
        )
        return [self._run(r) for r in rows]

    def resumable(self) -> list[str]:
        """Queued jobs, oldest first."""
        rows = self._query(
            "SELECT id FROM runs WHERE state = ? ORDER BY seq", (RunState.QUEUED.value,)
        )
        return [r[0] for r in rows]

    def same_config(self, run_id: str) -> list[str]:
        """The other jobs submitted with exactly this one's configuration, newest first."""
        rows = self._query(
            "SELECT id FROM runs WHERE kind = (SELECT kind FROM runs WHERE id = ?) AND "
            "config = (SELECT config FROM runs WHERE id = ?) AND id != ? ORDER BY seq DESC",
            (run_id, run_id, run_id),
        )
        return [r[0] for r in rows]

    def trials(self, run_id: str) -> list[TrialPublic]:
        rows = self._query(
            f"SELECT {TRIAL_COLUMNS} FROM trials WHERE run_id = ? ORDER BY rowid",
            (run_id,),
        )
        return [TrialPublic(**dict(zip(TrialPublic.model_fields, r, strict=True))) for r in rows]
