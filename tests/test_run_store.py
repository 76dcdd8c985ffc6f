"""The run database: a trial's failures stored and read back, and a database of a release
that did not record them opened as it is (those trials read back with none)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from cotransport.services.planner.artifacts import algorithm_results
from cotransport.services.planner.models import JobKind, RunCreate, TrialPublic
from cotransport.services.planner.store import RunStore

#: The trials table before the failures were recorded.
OLD_TRIALS = """
CREATE TABLE trials (
    run_id TEXT NOT NULL, algorithm TEXT NOT NULL, trial INTEGER NOT NULL,
    cost_total REAL NOT NULL, tracking REAL NOT NULL, input REAL NOT NULL,
    pose REAL NOT NULL, steps INTEGER NOT NULL, deadline_misses INTEGER NOT NULL,
    cost_total_executed REAL, input_executed REAL,
    PRIMARY KEY (run_id, algorithm, trial)
);
"""


def trial(k: int, cost: float, error_m: float | None, saturated: float | None) -> TrialPublic:
    return TrialPublic(
        algorithm="PO-HU", trial=k, cost_total=cost, cost_total_executed=cost, tracking=cost,
        input=0.0, input_executed=0.0, pose=0.0, steps=10, deadline_misses=0,
        ee_error_max=error_m, saturated_fraction=saturated,
    )  # fmt: skip


def test_failures_are_stored_and_counted(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "runs.db")
    config = RunCreate(algorithms=["PO-HU"], trials=3)
    store.insert("r1", JobKind.RUN, "fetch0", config)
    rows = [trial(0, 10.0, 0.05, 0.0), trial(1, 30.0, 0.15, 0.1), trial(2, 20.0, 0.25, 0.2)]
    store.add_trials("r1", rows, 30)
    assert store.trials("r1") == rows
    (result,) = algorithm_results(config, store.trials("r1"))
    assert (result.median, result.max) == (20.0, 30.0)
    assert (result.over_10cm, result.over_20cm) == (2 / 3, 1 / 3)
    assert result.saturated_fraction is not None
    assert abs(result.saturated_fraction - 0.1) < 1e-15
    store.close()


def test_a_database_without_the_failures_opens(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    db = sqlite3.connect(path)
    db.executescript(OLD_TRIALS)
    db.execute("INSERT INTO trials VALUES ('r0', 'PO-HU', 0, 5.0, 5.0, 0, 0, 10, 0, 5.0, 0)")
    db.commit()
    db.close()
    store = RunStore(path)
    (old,) = store.trials("r0")
    assert (old.cost_total, old.ee_error_max, old.saturated_fraction) == (5.0, None, None)
    config = RunCreate(algorithms=["PO-HU"], trials=1)
    (result,) = algorithm_results(config, [old])
    assert result.mean == 5.0
    assert result.over_20cm is None
    store.add_trials("r0", [trial(1, 7.0, 0.3, 0.5)], 20)
    (result,) = algorithm_results(config, store.trials("r0"))
    assert result.over_20cm == 1.0  # of the one trial that recorded it
    store.close()
