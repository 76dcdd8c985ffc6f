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

from .models import RunCreate, RunState

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    state TEXT NOT NULL,
    robot TEXT NOT NULL,
    config TEXT NOT NULL,
    created_ns INTEGER NOT NULL,
    started_ns INTEGER,
    finished_ns INTEGER,
    steps_done INTEGER NOT NULL DEFAULT 0,
    error TEXT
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
    PRIMARY KEY (run_id, algorithm, trial)
);
"""


@dataclass(frozen=True)
class RunRow:
    id: str
    state: RunState
    robot: str
    config: RunCreate
    created_ns: int
    started_ns: int | None
    finished_ns: int | None
    steps_done: int
    error: str | None


@dataclass(frozen=True)
class TrialRow:
    algorithm: str
    trial: int
    cost_total: float
    tracking: float
    input: float
    pose: float
    steps: int
    deadline_misses: int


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

    def insert(self, run_id: str, robot: str, config: RunCreate) -> None:
        with self._transaction() as db:
            (seq,) = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM runs").fetchone()
            db.execute(
                "INSERT INTO runs (id, seq, state, robot, config, created_ns) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    seq,
                    RunState.QUEUED.value,
                    robot,
                    config.model_dump_json(),
                    time.time_ns(),
                ),
            )

    def mark_running(self, run_id: str) -> bool:
        """queued -> running; False if the run is no longer queued (cancelled meanwhile)."""
        with self._transaction() as db:
            changed = db.execute(
                "UPDATE runs SET state = ?, started_ns = ? WHERE id = ? AND state = ?",
                (RunState.RUNNING.value, time.time_ns(), run_id, RunState.QUEUED.value),
            ).rowcount
        return bool(changed)

    def finish(
        self, run_id: str, state: RunState, steps_done: int, error: str | None = None
    ) -> None:
        with self._transaction() as db:
            db.execute(
                "UPDATE runs SET state = ?, finished_ns = ?, steps_done = ?, error = ? "
                "WHERE id = ?",
                (state.value, time.time_ns(), steps_done, error, run_id),
            )

    def cancel_queued(self, run_id: str) -> bool:
        """queued -> cancelled; False if it was not queued."""
        with self._transaction() as db:
            changed = db.execute(
                "UPDATE runs SET state = ?, finished_ns = ? WHERE id = ? AND state = ?",
                (RunState.CANCELLED.value, time.time_ns(), run_id, RunState.QUEUED.value),
            ).rowcount
        return bool(changed)

    def add_trial(self, run_id: str, row: TrialRow, steps_done: int) -> None:
        with self._transaction() as db:
            db.execute(
                "INSERT OR REPLACE INTO trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id, row.algorithm, row.trial, row.cost_total, row.tracking,
                    row.input, row.pose, row.steps, row.deadline_misses,
                ),
            )  # fmt: skip
            db.execute("UPDATE runs SET steps_done = ? WHERE id = ?", (steps_done, run_id))

    def interrupt_running(self) -> list[str]:
        """Mark every run left ``running`` (by a stop of the API) ``interrupted``."""
        with self._transaction() as db:
            ids = [
                r[0]
                for r in db.execute(
                    "SELECT id FROM runs WHERE state = ?", (RunState.RUNNING.value,)
                )
            ]
            db.execute(
                "UPDATE runs SET state = ?, finished_ns = ? WHERE state = ?",
                (RunState.INTERRUPTED.value, time.time_ns(), RunState.RUNNING.value),
            )
        return ids

    # ------------------------------------------------------------------ reads

    _COLUMNS = "id, state, robot, config, created_ns, started_ns, finished_ns, steps_done, error"

    @staticmethod
    def _run(row: tuple[Any, ...]) -> RunRow:
        config = RunCreate.model_validate(json.loads(row[3]))
        return RunRow(row[0], RunState(row[1]), row[2], config, *row[4:])

    def get(self, run_id: str) -> RunRow | None:
        rows = self._query(f"SELECT {self._COLUMNS} FROM runs WHERE id = ?", (run_id,))
        return self._run(rows[0]) if rows else None

    def page(
        self, limit: int = 100, offset: int = 0, state: RunState | None = None
    ) -> list[RunRow]:
        if state is None:
            rows = self._query(
                f"SELECT {self._COLUMNS} FROM runs ORDER BY seq DESC LIMIT ? OFFSET ?",
                (limit, offset),
            )
        else:
            rows = self._query(
                f"SELECT {self._COLUMNS} FROM runs WHERE state = ? "
                "ORDER BY seq DESC LIMIT ? OFFSET ?",
                (state.value, limit, offset),
            )
        return [self._run(r) for r in rows]

    def queued(self) -> list[str]:
        """Queued runs, oldest first."""
        rows = self._query(
            "SELECT id FROM runs WHERE state = ? ORDER BY seq", (RunState.QUEUED.value,)
        )
        return [r[0] for r in rows]

    def trials(self, run_id: str) -> list[TrialRow]:
        rows = self._query(
            "SELECT algorithm, trial, cost_total, tracking, input, pose, steps, deadline_misses "
            "FROM trials WHERE run_id = ? ORDER BY rowid",
            (run_id,),
        )
        return [TrialRow(*r) for r in rows]
