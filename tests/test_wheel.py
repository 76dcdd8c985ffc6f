"""The distribution as a user gets it: sdist and wheel built, the wheel installed alone (the
base install) into a fresh environment, a router and a pose worker started from its entry
points and one scoring request answered; nothing is read from the source tree."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import venv
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from cotransport.apps.stack import free_port
from cotransport.numerics.dare import CostWeights
from cotransport.numerics.kinematics import CARRY_POSTURE, FetchKinematics
from cotransport.numerics.planning import ScoreError, score_candidates

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "tests" / "wheel" / "score_through_worker.py"


class Installed(NamedTuple):
    """A fresh environment holding the wheel and its base dependencies only."""

    bin: Path
    home: Path  # a working directory outside the source tree
    env: dict[str, str]  # no PYTHONPATH, no user site

    def run(self, *argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(self.bin / argv[0]), *argv[1:]],
            cwd=self.home, env=self.env, capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip


#: Not part of a build's input: environments, caches, outputs, node's packages.
LOCAL = shutil.ignore_patterns(
    ".git", ".venv*", "build", "dist", "results", "node_modules", "*.egg-info", "*.so",
    "__pycache__", ".*_cache", "wheels",
)  # fmt: skip


def built(out: Path) -> tuple[Path, Path]:
    """``python -m build`` on a copy of the tree (a build writes into its source; two Pythons
    may build at once): the sdist, then the wheel built from it."""
    tree = out.parent / "tree"
    shutil.copytree(ROOT, tree, symlinks=True, ignore=LOCAL)
    proc = subprocess.run(
        [sys.executable, "-m", "build", "--outdir", str(out), str(tree)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (sdist,) = out.glob("cotransport-*.tar.gz")
    (wheel,) = out.glob("cotransport-*.whl")
    return sdist, wheel


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    tmp = tmp_path_factory.mktemp("wheel")
    sdist, wheel = built(tmp / "dist")
    assert sdist.name == f"cotransport-{version('cotransport')}.tar.gz"
    tag = f"cp{sys.version_info.major}{sys.version_info.minor}"
    assert f"-{tag}-{tag}-" in wheel.name, wheel.name  # the kernels compiled for this Python
    venv.create(tmp / "venv", with_pip=True)
    home = tmp / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "PYTHONHOME"}}
    env |= {"PYTHONNOUSERSITE": "1", "VIRTUAL_ENV": str(tmp / "venv")}
    env["PATH"] = f"{tmp / 'venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    result = Installed(tmp / "venv" / "bin", home, env)
    proc = result.run("python", "-m", "pip", "install", "-q", str(wheel), timeout_s=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return result


def test_the_base_install_holds_no_role_package(installed: Installed) -> None:
    proc = installed.run("python", "-m", "pip", "list", "--format", "json")
    names = {p["name"].lower() for p in json.loads(proc.stdout)}
    assert {"cotransport", "numpy", "eclipse-zenoh", "fastjsonschema", "pydantic"} <= names
    heavy = {"torch", "mujoco", "pin", "matplotlib", "fastapi", "uvicorn", "scipy", "mcap"}
    assert not names & heavy, names & heavy


def test_version(installed: Installed) -> None:
    proc = installed.run("cotransport", "--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"cotransport {version('cotransport')}"


@pytest.mark.parametrize(
    ("module", "message"),
    [
        ("cotransport.services.sim.service", "cotransport's simulator needs the [sim] extra"),
        ("cotransport.services.planner.service", "cotransport's planner needs the [planner] extra"),
        ("cotransport.services.recorder.service", "cotransport's recorder needs the [recorder]"),
        ("cotransport.numerics.prediction.predictor", "LSTM predictor needs the [predictor]"),
        ("cotransport.numerics.mujoco_backend", "MuJoCo backend needs the [sim] extra"),
        ("cotransport.apps.report", "cotransport's figures needs the [plots] extra"),
        ("cotransport.apps.bench", "cotransport's benchmark needs the [bench] extra"),
    ],
)
def test_a_role_without_its_extra_names_it(installed: Installed, module: str, message: str) -> None:
    proc = installed.run("python", "-c", f"import {module}")
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("cotransport.errors.MissingExtraError: "), proc.stderr[-2000:]
    assert message in last, last
    assert "pip install 'cotransport[" in last, last


def test_a_command_without_its_extra_names_it(installed: Installed) -> None:
    proc = installed.run("cotransport", "run", "--trials", "1", "--out", "run")
    assert proc.returncode == 2
    assert "needs the [plots] extra" in proc.stderr, proc.stderr[-2000:]


def scoring_request(path: Path) -> dict[str, np.ndarray]:
    """Twelve candidates around the carry pose, for two trials, H = 8."""
    rng = np.random.default_rng(17)
    theta0 = np.tile(CARRY_POSTURE, (2, 1)) + rng.uniform(-0.05, 0.05, (2, 8))
    candidates = theta0[:, None, :] + rng.uniform(-0.1, 0.1, (2, 6, 8))
    candidates[:, 0] = theta0
    base_xy = rng.uniform(-1.0, 1.0, (2, 2))
    start = FetchKinematics().ee_pose(base_xy, theta0)
    r_horizon = start[:, None, :] + np.linspace(0.0, 0.1, 9)[None, :, None] * [1, 0, 0, 0, 0, 0.2]
    arrays = {
        "Q": 1000.0 * np.eye(6),
        "R": np.eye(9),
        "Sigma": 0.4 * np.diag([0.015, 0.025, 0.015]) ** 2,
        "kappa": np.array(1.0),
        "candidates": candidates,
        "base_xy": base_xy,
        "theta0": theta0,
        "r_horizon": r_horizon,
    }
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return arrays


@pytest.fixture
def stack(installed: Installed, tmp_path: Path) -> Iterator[str]:
    """A router and a pose worker, each started by its installed console script."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    commands = {
        "router": ["cotransport-router", "--listen", endpoint],
        "worker": ["cotransport-pose-worker", "--id", "wheel0", "--connect", endpoint],
    }
    procs = {}
    for name, argv in commands.items():
        with (tmp_path / f"{name}.log").open("wb") as log:
            procs[name] = subprocess.Popen(
                [str(installed.bin / argv[0]), *argv[1:]],
                cwd=installed.home, env=installed.env, stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        for name, proc in procs.items():
            log_path = tmp_path / f"{name}.log"
            while not log_path.read_text().rstrip().endswith(" ready"):
                assert proc.poll() is None, log_path.read_text()[-2000:]
                assert time.monotonic() < deadline, f"{name} not ready: {log_path.read_text()}"
                time.sleep(0.05)
        yield endpoint
    finally:
        for proc in procs.values():
            proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            assert proc.wait(20) == 0
        worker_log = (tmp_path / "worker.log").read_text()
        assert "stopped after 2 batches" in worker_log, worker_log  # the probe, the request


def test_an_installed_worker_scores_what_the_source_scores(
    installed: Installed, stack: str, tmp_path: Path
) -> None:
    a = scoring_request(tmp_path / "request.npz")
    proc = installed.run(
        "python", str(CLIENT), stack, "wheel0", str(tmp_path / "request.npz"), timeout_s=90
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    answer = json.loads(proc.stdout)
    venv_root = installed.bin.parent
    for where in (answer["package"], answer["kernels"]):
        assert Path(where).is_relative_to(venv_root), where  # not the source tree
    assert set(answer["origins"]) == {"wheel0"}  # every cost from the worker
    weights = CostWeights(Q=a["Q"], R=a["R"], Sigma=a["Sigma"], kappa=float(a["kappa"]))
    expected = score_candidates(
        FetchKinematics(), weights, a["candidates"], a["base_xy"], a["theta0"],
        a["r_horizon"], 0.1, ScoreError.CANDIDATE,
    ).cost  # fmt: skip
    assert np.all(np.isfinite(expected))
    np.testing.assert_allclose(answer["costs"], expected, rtol=1e-12, atol=0)
