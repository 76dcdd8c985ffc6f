"""Paths of one's own: the CSV reader, the checks a robot needs, and a run along one."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from cotransport.errors import ParameterError
from cotransport.numerics.kinematics import FetchKinematics
from cotransport.numerics.trajectories import MAX_PATH_POINTS, check_path, read_path_csv
from cotransport.spec import Experiment, Grid, RunSpec

HEADER = "t,x,y,z,roll,pitch,yaw"


def walk(n: int = 60) -> list[str]:
    """A person walking 0.15 m/s along a gentle curve, one row every τ."""
    rows = []
    for i in range(n):
        y, yaw = 0.2 * math.sin(0.05 * i), 0.05 * math.sin(0.05 * i)
        rows.append(f"{0.1 * i:.1f},{0.015 * i:.4f},{y:.4f},0,0,0,{yaw:.4f}")
    return rows


def write(tmp_path: Path, lines: list[str], name: str = "walk.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_path_is_read_as_offsets_from_its_first_pose(tmp_path: Path) -> None:
    rows = read_path_csv(write(tmp_path, [HEADER, *walk()]))
    assert len(rows) == 60
    spec = RunSpec(path=rows)
    kin = FetchKinematics()
    r_tilde = spec.nominal(kin)
    start = RunSpec().nominal(kin)[0]  # the carry pose, where A starts too
    np.testing.assert_allclose(r_tilde[0], start)
    np.testing.assert_allclose(r_tilde - start, np.array(rows) - rows[0], atol=1e-12)
    assert spec.points() == 60
    assert spec.trajectory_name == "custom"


@pytest.mark.parametrize(
    ("lines", "said"),
    [
        (["x,y,z", "0,0,0"], "a header t,x,y,z,roll,pitch,yaw"),
        ([HEADER, "0,0,0,0,0,0,0", "0.2,0,0,0,0,0,0"], "line 3: t = 0.2, expected 0.1"),
        ([HEADER, "0,0,0,0,0,0,0", "0.1,0,zero,0,0,0,0"], "line 3"),
        ([HEADER, "0,0,0,0,0,0,0", "0.1,0,0,0,0,0"], "7 columns"),
        ([HEADER, "0,0,0,0,0,0,0", "0.1,0.3,0,0,0,0,0"], "0.300 m from row 0 to row 1"),
        ([HEADER, "0,0,0,0,0,0,0", "0.1,0,0,0,0,0,1.0"], "1.000 rad of yaw from row 0 to row 1"),
        ([HEADER, "0,0,0,0,0,0,0", "0.1,nan,0,0,0,0,0"], "finite numbers"),
        ([HEADER, "0,0,0,0,0,0,0"], "2 to 3000 rows"),
    ],
)
def test_a_bad_file_is_refused_naming_where(tmp_path: Path, lines: list[str], said: str) -> None:
    with pytest.raises(ParameterError, match=re.escape(said)):
        read_path_csv(write(tmp_path, lines))


def test_a_yaw_that_wraps_is_a_small_step() -> None:
    rows = [[0.0, 0, 0, 0, 0, 3.1], [0.01, 0, 0, 0, 0, -3.1]]  # 0.08 rad across ±π
    check_path(rows)


def test_the_specification_checks_a_path_from_the_api_too() -> None:
    with pytest.raises(ValidationError, match=r"steps of at most 0\.1 m"):
        RunSpec(path=[[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]])
    with pytest.raises(ValidationError, match="less than or equal to 2"):
        RunSpec(path=[[0, 0, 0, 0, 0, 0], [0.01, 0, 0, 0, 0, 0]], n_points=10)
    with pytest.raises(ValidationError):
        RunSpec(path=[[0.0] * 6] * (MAX_PATH_POINTS + 1))
    with pytest.raises(ValidationError, match=r"set grid\.trajectory to null"):
        Experiment(run=RunSpec(path=[[0.0] * 6] * 3))
    cells = Experiment(run=RunSpec(path=[[0.0] * 6] * 3), grid=Grid(trajectory=None)).cells()
    assert {c.name for c in cells} == {"custom_P", "custom_N"}


def test_run_and_trajectories_take_a_file(tmp_path: Path) -> None:
    csv = write(tmp_path, [HEADER, *walk(40)])
    cli = [sys.executable, "-m", "cotransport.apps.cli"]
    run = subprocess.run(
        [*cli, "run", "--trajectory", str(csv), "--trials", "1", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "trajectory custom" in run.stdout
    assert RunSpec.model_validate_json((tmp_path / "r" / "spec.json").read_text()).points() == 40
    shown = subprocess.run(
        [*cli, "trajectories", str(csv), "--out", str(tmp_path / "t")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert shown.returncode == 0, shown.stderr
    assert "walk.csv" in shown.stdout
    assert (tmp_path / "t" / "trajectories.png").read_bytes()[:4] == b"\x89PNG"
    bad = write(tmp_path, [HEADER, "0,0,0,0,0,0,0", "0.1,0.5,0,0,0,0,0"], "bad.csv")
    refused = subprocess.run(
        [*cli, "run", "--trajectory", str(bad), "--out", str(tmp_path / "b")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert refused.returncode == 2
    assert "0.500 m from row 0 to row 1" in refused.stderr


def test_table1_sweeps_a_file_or_the_named_trajectories(tmp_path: Path) -> None:
    """``table1 --trajectory`` takes one CSV path or built-in names (the first A and B under
    their names reproduce earlier tables); the file's cells equal a run along it."""
    csv = write(tmp_path, [HEADER, *walk(30)])
    cli = [sys.executable, "-m", "cotransport.apps.cli", "table1", "--trials", "1"]
    algorithms = ["--algorithms", "PO-HU,NPO-HU"]
    table = subprocess.run(
        [*cli, *algorithms, "--trajectory", str(csv), "--out", str(tmp_path / "t")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert table.returncode == 0, table.stderr
    rows = (tmp_path / "t" / "table1.csv").read_text().splitlines()
    assert {row.split(",")[0] for row in rows[1:]} == {"custom_P", "custom_N"}
    assert (tmp_path / "t" / "fig4_accumulated_cost.png").read_bytes()[:4] == b"\x89PNG"
    nominal = next(r for r in rows if r.startswith("custom_N,1000.0000,0.4000,PO-HU,paper,"))
    run = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "run", "--trajectory", str(csv),
         "--trials", "1", "--algorithms", "PO-HU", "--sampling", "random",
         "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert float(nominal.split(",")[5]) == pytest.approx(summary["PO-HU"]["C_total"], abs=1e-4)
    named = subprocess.run(
        [*cli, *algorithms, "--trajectory", "slalom,meander", "--n-points", "20",
         "--out", str(tmp_path / "n")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert named.returncode == 0, named.stderr
    cells = {r.split(",")[0] for r in (tmp_path / "n" / "table1.csv").read_text().split()[1:]}
    assert cells == {"slalom_P", "slalom_N", "meander_P", "meander_N"}
    unknown = subprocess.run(
        [*cli, "--trajectory", "A,C", "--out", str(tmp_path / "u")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert unknown.returncode == 2
    assert "expected one of 'A', 'B', 'slalom', 'meander', got 'C'" in unknown.stderr


def test_table1_trajectory_names_are_checked() -> None:
    from cotransport.apps.options import trajectory_names
    from cotransport.errors import UnknownNameError

    assert trajectory_names(" slalom, meander,") == ["slalom", "meander"]
    with pytest.raises(ParameterError, match="each once"):
        trajectory_names("A,A")
    with pytest.raises(UnknownNameError, match="got 'C'"):
        trajectory_names("A,C")


def test_a_csv_path_with_a_comma_in_its_name(tmp_path: Path) -> None:
    folder = tmp_path / "a,b"
    folder.mkdir()
    csv = write(folder, [HEADER, *walk(12)])
    table = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "table1", "--trials", "1",
         "--algorithms", "PO-HU", "--candidates", "1", "--trajectory", str(csv),
         "--out", str(tmp_path / "t")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert table.returncode == 0, table.stderr
    # one candidate: no spread to report, and the report is still written
    text = (tmp_path / "t" / "table1.md").read_text()
    assert "custom_N" in text
    assert "### The disturbance term" not in text
    too_long = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "table1", "--trajectory", str(csv),
         "--n-points", "50", "--out", str(tmp_path / "u")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert too_long.returncode == 2
    assert "--n-points" in too_long.stderr
    assert "Traceback" not in too_long.stderr


def test_a_sweep_without_the_figure_cell_still_reports(tmp_path: Path) -> None:
    from cotransport.apps import report
    from cotransport.apps.experiments import Sweep, run_sweep, summarize

    run = RunSpec(algorithms=["PO-HU", "NPO-HU"], trials=1, n_points=8, sampling="random")
    grid = Grid(trajectory=["slalom"], reference=["nominal"], Q=[500.0], q=[0.4])
    sweep = Sweep(Experiment(run=run, grid=grid), chunk=1)
    units = run_sweep(tmp_path, sweep, jobs=1)
    report.write_markdown(tmp_path / "table1.md", sweep, summarize(sweep, units), 1.0, units)
    assert report.figure_paths(tmp_path, sweep, units) is None
    assert report.figure_accumulated_cost(tmp_path, sweep, units) is None
    text = (tmp_path / "table1.md").read_text()
    # the slalom stands in for the paper's A: its row is compared with A_N's
    assert "slalom_N stands in for the paper's A_N" in text
    assert "(852)" in text  # the paper's NPO-HU, A_N, Q = 500, q = 0.4
