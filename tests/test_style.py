"""The code stays ruff- and mypy-clean (the checks run as part of the suite)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def check(*args: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff() -> None:
    check("ruff", "check", ".")
    check("ruff", "format", "--check", ".")


def test_mypy() -> None:
    check("mypy")
