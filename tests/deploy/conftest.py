"""The project's images, built once per test session for every compose test."""

from __future__ import annotations

import time

import pytest

from .helpers import Images, podman_env, run


@pytest.fixture(scope="session")
def images() -> Images:
    """Every service image of docker-compose.yml and the Python router, built from this
    checkout by scripts/build-images (docs/deploy.md's command); after `make test`'s own
    build, podman's cache."""
    env = podman_env()
    started = time.monotonic()
    run(["scripts/build-images"], env, timeout_s=1500)
    return Images(env, round(time.monotonic() - started, 2))
