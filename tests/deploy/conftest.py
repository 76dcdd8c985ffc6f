"""The project's images, built once per test session for every compose test."""

from __future__ import annotations

import time

import pytest

from .helpers import Images, podman_env, run

#: Any non-empty token lets podman-compose read docker-compose.yml (it requires one).
BUILD_TOKEN = "build-only-token-0123456789"


@pytest.fixture(scope="session")
def images() -> Images:
    """Every service image of docker-compose.yml, built from this checkout.

    The stages every image shares are built first (the planner's), then all services:
    podman-compose builds services in parallel, which would run the shared stages several
    times at once on a cold cache.
    """
    env = podman_env()
    env["COTRANSPORT_API_TOKEN"] = BUILD_TOKEN
    files = ["-f", "docker-compose.yml", "-f", "tests/deploy/compose.test.yml"]
    run(["deploy/podman/wheelhouse.sh", "wheels"], env, timeout_s=300)
    started = time.monotonic()
    run(["podman-compose", *files, "build", "planner"], env, timeout_s=1500)
    run(["podman-compose", *files, "build"], env, timeout_s=1500)
    return Images(env, round(time.monotonic() - started, 2))
