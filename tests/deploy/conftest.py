"""The project's images, built once per test session for every compose test."""

from __future__ import annotations

import time

import pytest

from .helpers import PYTHON_ROUTER, Images, podman_env, run


@pytest.fixture(scope="session")
def images() -> Images:
    """Every service image of docker-compose.yml and the Python router, built from this
    checkout with the command docs/deploy.md gives: `--parallel 1` builds one image at a
    time, so the stages they share are built once, by the first, and reused by the others
    (podman-compose otherwise builds every service at once, each its own copy of them)."""
    env = podman_env()
    files = [a for name in PYTHON_ROUTER for a in ("-f", name)]
    run(["deploy/podman/wheelhouse.sh", "wheels"], env, timeout_s=300)
    started = time.monotonic()
    run(["podman-compose", *files, "--parallel", "1", "build"], env, timeout_s=1500)
    return Images(env, round(time.monotonic() - started, 2))
