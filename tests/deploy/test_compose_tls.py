"""The compose files for nodes on other machines: the central host with deploy/compose.tls.yml
(mutual TLS on the router, access control by certificate) and pose workers from
deploy/compose.worker.yml, each side with its own certificate from deploy/tls/make-certs.sh.

The "other machine" is a second compose project on the central project's network; the
router is the user-facing Python one (deploy/compose.python-router.yml, no registry here),
and the only test-specific part is the network (compose.test-worker.yml). The central host
runs no pose worker of its own, so every candidate scored away from the planner crossed a
TLS link.
"""

from __future__ import annotations

import os
import secrets
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from cotransport.apps.stack import free_port

from .helpers import (
    REPO,
    Api,
    Compose,
    Images,
    api_token_secret,
    in_process_cost,
    run,
    step_sources,
    submit,
    wait_for,
)

pytestmark = pytest.mark.timeout(900)

REMOTE_WORKERS = 2
IMAGE_UID = 10001  # the images' user, who must read its key


@dataclass
class Deployment:
    central: Compose
    workers: Compose
    api: Api
    certs: Path


@pytest.fixture(scope="module")
def deployment(images: Images, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    certs = tmp_path_factory.mktemp("certs")
    make = [str(REPO / "deploy" / "tls" / "make-certs.sh"), "-o", str(certs)]
    subprocess.run(
        [*make, "router:router", "pose-worker@worker-b"], check=True, capture_output=True
    )
    for key in ("router.key", "worker-b.key"):  # as docs/deploy.md says: both read by uid 10001
        os.chown(certs / key, IMAGE_UID, -1)
    env = {k: v for k, v in images.env.items() if not k.startswith("COTRANSPORT_API_TOKEN")}
    secrets_dir = tmp_path_factory.mktemp("secrets")
    token = api_token_secret(secrets_dir)
    env.update(
        COTRANSPORT_SECRETS_DIR=str(secrets_dir),
        COTRANSPORT_API_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_ZENOH_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_ZENOH_TLS_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_TLS_DIR=str(certs),
        COTRANSPORT_POSE_WORKERS="0",
        COTRANSPORT_LOCAL_CHOICE="false",  # the tests exercise the workers: every step to them
    )
    central = Compose(
        f"cotransport-tls-{secrets.token_hex(3)}",
        env,
        ("docker-compose.yml", "deploy/compose.tls.yml", "deploy/compose.python-router.yml"),
    )
    worker_env = dict(images.env)
    worker_env.update(
        COTRANSPORT_ROUTER="tls/router:7448",
        COTRANSPORT_TLS_DIR=str(certs),
        COTRANSPORT_TLS_NODE="worker-b",
        COTRANSPORT_POSE_WORKERS=str(REMOTE_WORKERS),
        COTRANSPORT_TEST_NETWORK=f"{central.project}_default",
    )
    workers = Compose(
        f"{central.project}-workers",
        worker_env,
        ("deploy/compose.worker.yml", "tests/deploy/compose.test-worker.yml"),
    )
    try:
        started = time.monotonic()
        central("up", "-d", "planner", timeout_s=300)
        api = Api(f"http://{env['COTRANSPORT_API_PUBLISH']}", token)
        wait_for("the API's /healthz", api.alive, 120)
        workers("up", "-d", timeout_s=300)
        wait_for(
            f"{REMOTE_WORKERS} workers over TLS",
            lambda: api.request("GET", "/workers")["count"] == REMOTE_WORKERS,
            120,
        )
        central.timed("up_to_remote_workers_live_s", started)
        yield Deployment(central, workers, api, certs)
    finally:
        try:
            workers.down()
        finally:
            central.down()


def test_remote_workers_join_over_mutual_tls_and_do_the_work(
    deployment: Deployment, tmp_path: Path
) -> None:
    api = deployment.api
    run_id = submit(api, algorithms=["PO-HU"], n_points=80)
    result = api.wait_run(run_id, 300)
    assert result["state"] == "finished", result.get("error")
    trial = result["trials"][0]
    expected = in_process_cost({"variant": "PO-HU", "n_points": 80})
    assert abs(trial["cost_total"] - expected) <= 1e-9 * expected
    remote = {w["id"] for w in api.request("GET", "/workers")["workers"]}
    assert len(remote) == REMOTE_WORKERS
    steps = step_sources(
        api.request("GET", f"/runs/{run_id}/artifacts/recording.mcap"), tmp_path, "fetch0"
    )
    assert len(steps) == 79
    assert all(sources <= remote | {"local"} for _, _, sources in steps)
    # one robot's candidates go to one worker a step, the remote workers taking turns (one
    # late twice on a loaded machine is left out for a second): every one takes part
    for worker in remote:
        assert any(worker in sources for _, _, sources in steps), worker


def test_only_the_tls_port_faces_the_network_by_default(deployment: Deployment) -> None:
    """The shipped defaults (no COTRANSPORT_*_PUBLISH set): the API and the plain Zenoh port
    on loopback, the TLS port on every interface."""
    env = {k: v for k, v in deployment.central.env.items() if not k.endswith("_PUBLISH")}
    files = ["-f", "docker-compose.yml", "-f", "deploy/compose.tls.yml"]
    config = run(["podman-compose", *files, "config"], env).stdout
    assert published(config, "router") == ["127.0.0.1:7447:7447", "0.0.0.0:7448:7448"]
    assert published(config, "planner") == ["127.0.0.1:8000:8000"]


def published(config: str, service: str) -> list[str]:
    """The ``ports`` of ``service`` in podman-compose's normalized YAML (one item a line)."""
    lines = config.splitlines()
    start = lines.index(f"  {service}:")
    ports: list[str] = []
    in_ports = False
    for line in lines[start + 1 :]:
        if not line.startswith("    "):
            break
        if line.startswith("    ports:"):
            in_ports = True
        elif in_ports and line.startswith("    - "):
            ports.append(line.removeprefix("    - ").strip("'\""))
        else:
            in_ports = False
    return ports


def test_a_worker_that_cannot_read_its_key_is_refused(deployment: Deployment) -> None:
    unreadable = deployment.certs / "unreadable"
    unreadable.mkdir()
    for name in ("ca.pem", "worker-b.pem", "worker-b.key"):
        (unreadable / name).write_bytes((deployment.certs / name).read_bytes())
    (unreadable / "worker-b.key").chmod(0o600)  # root's: not the image user's
    env = {**deployment.workers.env, "COTRANSPORT_TLS_DIR": str(unreadable)}
    argv = ["podman-compose", "-p", f"{deployment.workers.project}-x",
            "-f", "deploy/compose.worker.yml", "-f", "tests/deploy/compose.test-worker.yml",
            "run", "--rm", "pose_worker"]  # fmt: skip
    proc = run(argv, env, timeout_s=120, check=False)
    assert proc.returncode != 0
    assert "node.key is not readable by this user" in proc.stdout + proc.stderr


def test_a_wrong_node_name_stops_before_anything_starts(deployment: Deployment) -> None:
    """A COTRANSPORT_TLS_NODE with no files: compose refuses the mount, with its path,
    instead of making empty folders where the certificate and key should be."""
    env = {**deployment.workers.env, "COTRANSPORT_TLS_NODE": "worker-typo"}
    argv = ["podman-compose", "-p", f"{deployment.workers.project}-y",
            "-f", "deploy/compose.worker.yml", "-f", "tests/deploy/compose.test-worker.yml",
            "run", "--rm", "pose_worker"]  # fmt: skip
    proc = run(argv, env, timeout_s=120, check=False)
    assert proc.returncode != 0
    missing = deployment.certs / "worker-typo.pem"
    assert f"bind source path does not exist: {missing}" in proc.stdout + proc.stderr
    assert not missing.exists()
    assert not (deployment.certs / "worker-typo.key").exists()
