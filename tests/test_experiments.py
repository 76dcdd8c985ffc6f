"""The Table I engine: the command end to end on a small grid, resume, determinism, input."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cotransport.apps.experiments import Sweep, run_sweep, summarize
from cotransport.errors import CotransportError, ParameterError
from cotransport.spec import Experiment, Grid, RunSpec

COMMAND = [sys.executable, "-m", "cotransport.apps.cli", "table1"]


def test_table1_command_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "t1"
    proc = subprocess.run(
        [*COMMAND, "--trials", "2", "--n-points", "100", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "[64/64]" in proc.stdout  # progress, unit by unit
    rows = list(csv.DictReader((out / "table1.csv").open()))
    assert len(rows) == 16 * 4 * 2  # both accountings
    assert list(rows[0]) == [
        "traj",
        "Q",
        "q",
        "algorithm",
        "accounting",
        "mean",
        "std",
        "ci95",
        "n",
        "median",
        "p95",
        "max",
        "over_10cm",
        "over_20cm",
        "saturated_fraction",
        "design",
    ]
    assert {r["design"] for r in rows} == {"paper"}  # Table I is the paper's reproduction
    for r in rows:
        assert float(r["median"]) <= float(r["p95"]) <= float(r["max"])
        assert {float(r["over_10cm"]), float(r["over_20cm"])} <= {0.0, 0.5, 1.0}  # of 2
        assert float(r["over_20cm"]) <= float(r["over_10cm"])
    assert [r["accounting"] for r in rows[:2]] == ["paper", "executed"]
    assert {r["traj"] for r in rows} == {"A_P", "A_N", "B_P", "B_N"}
    assert all(r["n"] == "2" and float(r["mean"]) > 0 for r in rows)
    md = (out / "table1.md").read_text()
    assert "(744)" in md  # the paper's A_P, Q = 1000, q = 0.4 PO-HU beside ours
    assert "best (paper)" in md
    assert "### Charging the executed commands" in md
    assert "candidate design `paper` (the paper's: 12 candidates" in md
    assert "### Failures" in md
    assert "(p " in md  # signed-rank p-values beside the paired CIs
    assert "## Claims" in md
    assert "by the signed-rank test" in md
    assert "PO-HU has the lowest C_total in every cell (Table I)" in md
    for name in ("fig3_paths", "fig4_accumulated_cost", "fig5_step_time"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"


def test_table1_runs_with_any_design(tmp_path: Path) -> None:
    out = tmp_path / "rings"
    argv = ["--trials", "2", "--n-points", "30", "--trajectory", "A", "--design", "rings"]
    proc = subprocess.run(
        [*COMMAND, *argv, "--algorithms", "PO-HU,NPO-HU", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "table1.csv").open()))
    assert {r["design"] for r in rows} == {"rings"}
    md = (out / "table1.md").read_text()
    assert "candidate design `rings` (ours, not the paper's" in md
    assert "PO-HU is significantly better than NPO-HU where Table I marks †" in md


SMALL: dict[str, Any] = {
    "trials": 3,
    "chunk": 1,
    "trajectory": ["A"],
    "algorithms": ["PO-HU", "NPO-HU"],
    "n_points": 100,  # the resume and its bookkeeping, not the whole walk
}
GRID_FIELDS = set(Grid.model_fields)


def SweepConfig(chunk: int = 25, weights: str = "", **fields: Any) -> Sweep:
    """A sweep from the fields of the run and of the grid, as the table1 command makes it."""
    grid = {k: v for k, v in fields.items() if k in GRID_FIELDS}
    run = RunSpec(**{k: v for k, v in fields.items() if k not in GRID_FIELDS})
    return Sweep(Experiment(run=run, grid=Grid(**grid)), chunk=chunk, lstm_weights=weights)


def test_resume_redoes_only_missing_units(tmp_path: Path) -> None:
    config = SweepConfig(**SMALL)
    first = summarize(config, run_sweep(tmp_path, config, jobs=2, progress=lambda s: None))
    units = sorted((tmp_path / "units").glob("*.npz"))
    assert len(units) == 8 * 2 * 3
    units[5].unlink()
    units[17].unlink()
    messages: list[str] = []
    again = summarize(config, run_sweep(tmp_path, config, jobs=2, progress=messages.append))
    assert messages[0] == "resuming: 46 of 48 units already done"
    assert len(messages) == 3  # the resume line and two units
    assert again == first  # same seed, same numbers
    fresh = tmp_path / "fresh"
    assert summarize(config, run_sweep(fresh, config, jobs=1, progress=lambda s: None)) == first


def test_a_cut_unit_file_and_leftovers_are_computed_again(tmp_path: Path) -> None:
    """A unit file cut short and a killed writer's leftovers (this release's ``.npz.tmp``,
    an older one's ``.npz.tmp.npz``) are not results: removed, the cut unit redone."""
    one_cell = {**SMALL, "reference": ["nominal"], "Q": [1000.0], "q": [0.4], "n_points": 20}
    config = SweepConfig(**one_cell)
    first = summarize(config, run_sweep(tmp_path, config, jobs=1, progress=lambda s: None))
    units = tmp_path / "units"
    cut = sorted(units.glob("*.npz"))[2]
    cut.write_bytes(cut.read_bytes()[:-100])
    (units / f"{cut.name}.tmp.npz").write_bytes(b"PK\x03\x04")
    (units / f"{cut.name}.tmp").write_bytes(b"PK\x03\x04")
    messages: list[str] = []
    again = summarize(config, run_sweep(tmp_path, config, jobs=1, progress=messages.append))
    assert messages[0] == "resuming: 5 of 6 units already done"
    assert again == first
    assert sorted(p.suffix for p in units.iterdir()) == [".npz"] * 6


def test_a_unit_of_an_older_layout_is_computed_again(tmp_path: Path) -> None:
    """A unit written before the failure columns (no worst EE error, no saturated share) is
    not taken as done: it is computed again, and the summary has them."""
    one_cell = {**SMALL, "reference": ["nominal"], "Q": [1000.0], "q": [0.4], "n_points": 20}
    config = SweepConfig(**one_cell)
    first = summarize(config, run_sweep(tmp_path, config, jobs=1, progress=lambda s: None))
    old = sorted((tmp_path / "units").glob("*.npz"))[1]
    new = {"ee_error_max", "saturated_fraction"}
    with np.load(old) as stored:
        kept = {k: stored[k] for k in stored.files if k not in new}
    np.savez(old, **kept)
    messages: list[str] = []
    again = summarize(config, run_sweep(tmp_path, config, jobs=1, progress=messages.append))
    assert messages[0] == "resuming: 5 of 6 units already done"
    assert again == first


def test_a_resume_with_another_configuration_is_refused(tmp_path: Path) -> None:
    one_cell = {**SMALL, "reference": ["nominal"], "Q": [1000.0], "q": [0.4], "n_points": 20}
    run_sweep(tmp_path, SweepConfig(**one_cell), jobs=1, progress=lambda s: None)
    other = SweepConfig(**{**one_cell, "seed": 1})
    with pytest.raises(ParameterError, match="same configuration"):
        run_sweep(tmp_path, other, jobs=1, progress=lambda s: None)


def test_seeds_give_different_humans(tmp_path: Path) -> None:
    means = []
    for seed in (0, 7):
        config = SweepConfig(
            trials=2, chunk=1, seed=seed, trajectory=["A"], reference=["nominal"],
            algorithms=["NPO-HU"],
        )  # fmt: skip
        rows = summarize(config, run_sweep(tmp_path / str(seed), config, jobs=1, progress=print))
        means.append(rows[0]["mean"])
    assert not np.isclose(means[0], means[1])


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["--trials", "0"], "trials"),
        (["--backend", "gazebo"], "backend"),
        (["--out", "/proc/nope"], "--out"),
    ],
)
def test_bad_input_fails_before_work(tmp_path: Path, args: list[str], name: str) -> None:
    out = [] if "--out" in args else ["--out", str(tmp_path / "x")]
    proc = subprocess.run([*COMMAND, *args, *out], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert name in proc.stderr
    assert "[1/" not in proc.stdout


def test_missing_or_corrupt_weights(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a weights file")
    for weights in (bad, tmp_path / "missing.pt"):
        config = SweepConfig(**{**SMALL, "weights": str(weights)})
        with pytest.raises(CotransportError, match=weights.name):
            run_sweep(tmp_path / "out", config, jobs=1, progress=lambda s: None)
        assert not list((tmp_path / "out" / "units").glob("*.npz"))
