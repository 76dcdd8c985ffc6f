"""The ``cotransport`` command as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

COMMAND = [sys.executable, "-m", "cotransport.apps.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*COMMAND, *args], capture_output=True, text=True, timeout=300)


def test_run_prints_costs_and_writes_a_plot(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = run("run", "--trajectory", "A", "--trials", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    for word in ("PO-HU", "NPO-HU", "C_total"):
        assert word in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"PO-HU", "NPO-HU"}
    for row in summary.values():
        parts = row["tracking"] + row["input"] + row["pose"]
        assert abs(row["C_total"] - parts) < 1e-9 * row["C_total"]
    png = (out / "paths_A.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 10_000


def test_bad_input_fails_before_work(tmp_path: Path) -> None:
    cases = [
        (["--trajectory", "Z"], "trajectory"),
        (["--algorithms", "PO-HU,XX"], "variant"),
        (["--trials", "0"], "--trials"),
        (["--q", "-1"], "q"),
        (["--horizon", "0"], "horizon"),
        (["--out", "/proc/cotransport-cannot-write"], "/proc/cotransport-cannot-write"),
    ]
    for args, name in cases:
        out = ["--out", str(tmp_path / "x")] if "--out" not in args else []
        proc = run("run", *args, *out)
        assert proc.returncode == 2, (args, proc.stderr)
        assert name in proc.stderr, (args, proc.stderr)
        assert "Traceback" not in proc.stderr


def test_demo_shows_the_workers_at_work(tmp_path: Path) -> None:
    """``cotransport demo`` (``make demo``'s job), Table I at one trial: after the single
    robot's trials (scored in the planner: faster than a worker's round trip), an
    experiment's batch through the same stack, which goes to the workers (its 2,400
    candidates a step are more than may stay in the planner, whatever the machine's speed:
    the pool's rule forces it), with C_total equal to in process."""
    out = tmp_path / "demo"
    proc = subprocess.run(
        [*COMMAND, "demo", "--trials", "1", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = [json.loads(line) for line in (out / "stack" / "experiment.jsonl").open()]
    assert len(rows) == 200
    scored_by = rows[0]["scored_by"]
    workers = {who: share for who, share in scored_by.items() if who != "local"}
    assert set(workers) <= {"w0", "w1"}
    assert sum(workers.values()) > 0.5  # the workers did the experiment's scoring
    assert "through the stack:" in proc.stdout
    assert "candidates scored: " in proc.stdout
    assert "largest difference" in proc.stdout
