"""Every field of the run specification reaches where it acts, through every entry point.

The same specification, every field away from its default, goes through the ``cotransport``
command in process, ``cotransport stack``, ``cotransport-planner run`` and ``POST /runs``.
The sim and the predictor echo the SHA-256 of the specification they validated and act on,
and the planner refuses a run whose services act on another one; each entry point reports
the specification it ran. Through the stack the same flags give the same C_total as in
process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cotransport.apps.experiments import run_trials
from cotransport.apps.stack import Stack
from cotransport.spec import RunSpec
from test_spec import OFF_DEFAULT, flags

from .helpers import ApiServer

#: Lockstep (the in-process engine has no wall clock); the realtime clock is checked alone.
LOCKSTEP = {**OFF_DEFAULT, "clock": "lockstep"}


def planner_lines(stdout: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]


def in_process(values: dict[str, Any]) -> dict[tuple[str, int], float]:
    spec = RunSpec(**values)
    out: dict[tuple[str, int], float] = {}
    for variant in spec.algorithms:
        costs = run_trials(spec, variant, range(spec.trials)).cost_total
        out |= {(variant.value, k): float(c) for k, c in enumerate(costs)}
    return out


def test_in_process_command_runs_the_whole_specification(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "run", *flags(LOCKSTEP),
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert RunSpec.model_validate_json((tmp_path / "spec.json").read_text()) == RunSpec(**LOCKSTEP)
    summary = json.loads((tmp_path / "summary.json").read_text())
    expected = in_process(LOCKSTEP)
    for variant in LOCKSTEP["algorithms"]:
        mean = sum(expected[(variant, k)] for k in range(2)) / 2
        assert summary[variant]["C_total"] == pytest.approx(mean, rel=1e-12)


def test_stack_command_gives_the_in_process_numbers(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport.apps.cli", "stack", *flags(LOCKSTEP),
         "--workers", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    expected = in_process(LOCKSTEP)
    lines = planner_lines((tmp_path / "trials.jsonl").read_text())
    assert len(lines) == len(expected)
    for line in lines:
        assert RunSpec(**line["spec"]) == RunSpec(**LOCKSTEP)
        cost = expected[(line["variant"], line["trial"])]
        assert abs(line["cost_total"] - cost) <= 1e-9 * cost


def test_planner_command_takes_every_flag(stack: Stack) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cotransport.services.planner", "run", "--json",
         "--connect", stack.endpoint, "--robot", "entry-cli", *flags(OFF_DEFAULT)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = planner_lines(proc.stdout)
    assert len(lines) == 4  # 2 algorithms × 2 trials
    for line in lines:  # the sim and predictor echoed its digest, or the run had failed
        assert RunSpec(**line["spec"]) == RunSpec(**OFF_DEFAULT)
        assert line["steps"] == OFF_DEFAULT["n_points"] - 1


def test_http_api_takes_every_field(api: ApiServer) -> None:
    done = api.wait(api.submit(**LOCKSTEP), timeout_s=600)
    assert done["state"] == "finished", done.get("error")
    config = {k: done["config"][k] for k in RunSpec.model_fields}
    assert RunSpec(**config) == RunSpec(**LOCKSTEP)
    expected = in_process(LOCKSTEP)
    for trial in done["trials"]:
        key = (trial["algorithm"], trial["trial"])
        assert trial["cost_total"] == pytest.approx(expected[key], rel=1e-9)


def test_planner_command_sends_every_step_to_the_workers_when_told(stack: Stack) -> None:
    """``COTRANSPORT_LOCAL_CHOICE=false`` holds for ``cotransport-planner run`` as for the
    API: one robot's steps, which the planner would keep where that is faster, go out."""
    one_robot = flags({"trajectory": "A", "n_points": 30, "trials": 1, "algorithms": ["PO-HU"]})
    base = [
        sys.executable, "-m", "cotransport.services.planner", "run", "--json",
        "--connect", stack.endpoint, "--robot", "entry-local", "--workers", "2", *one_robot,
        "--deadline", "1.0",  # a busy machine's late share would be scored here
    ]  # fmt: skip
    env = {**os.environ, "COTRANSPORT_LOCAL_CHOICE": "false"}
    proc = subprocess.run(base, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr
    (line,) = planner_lines(proc.stdout)
    assert line["scored_by_workers"] > 0.9, line["scored_by"]  # the probe aside, all of it
    env["COTRANSPORT_LOCAL_CHOICE"] = "maybe"
    proc = subprocess.run(base, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 2
    assert "COTRANSPORT_LOCAL_CHOICE='maybe': true or false" in proc.stderr
