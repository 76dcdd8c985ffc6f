"""docker-compose.yml for real: the images built, the deployment up under podman-compose and
scaled to three pose workers, the API's token as a compose secret, experiments over the
REST API from the host, a worker killed mid-run, the recorder's file, every service stopped
by SIGTERM, `down` leaving nothing behind.

The files are the user's: docker-compose.yml with deploy/compose.python-router.yml (no
registry here: the Python router from the project's image instead of eclipse/zenoh). Build,
start-up and fault timings go to results/deploy/compose-timings.json; nothing asserts a time.
"""

from __future__ import annotations

import json
import secrets
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cotransport.apps.stack import free_port
from cotransport.runtime.recording import read_messages
from stack.foxglove_client import FoxgloveClient, ReferenceV1Client

from .helpers import (
    REPO,
    Api,
    ApiError,
    Compose,
    Images,
    api_token_secret,
    image,
    in_process_cost,
    run,
    step_sources,
    submit,
    wait_for,
)

pytestmark = pytest.mark.timeout(1500)  # a cold build (no image cached) takes minutes

WORKERS = 3
ROBOT = "fetch0"
TIMINGS = REPO / "results" / "deploy" / "compose-timings.json"
SERVICES = ("router", "planner", "pose_worker", "predictor", "sim", "recorder", "viz")


@pytest.fixture(scope="module")
def compose(images: Images, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Compose]:
    env = {k: v for k, v in images.env.items() if not k.startswith("COTRANSPORT_API_TOKEN")}
    secrets_dir = tmp_path_factory.mktemp("secrets")
    env.update(
        COTRANSPORT_SECRETS_DIR=str(secrets_dir),
        COTRANSPORT_API_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_ZENOH_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_VIZ_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_VIZ_V1_PUBLISH=f"127.0.0.1:{free_port()}",
        COTRANSPORT_ROBOT=ROBOT,
        COTRANSPORT_LOCAL_CHOICE="false",  # the tests exercise the workers: every step to them
    )
    deployment = Compose(f"cotransport-test-{secrets.token_hex(3)}", env)
    deployment.token = api_token_secret(secrets_dir)
    deployment.timings["build_s"] = images.build_s
    try:
        yield deployment
    finally:
        try:
            deployment.down()
        finally:
            TIMINGS.parent.mkdir(parents=True, exist_ok=True)
            TIMINGS.write_text(json.dumps(deployment.timings, indent=2) + "\n")
            print(f"\ncompose timings ({TIMINGS}):", json.dumps(deployment.timings))


@pytest.fixture(scope="module")
def api(compose: Compose) -> Api:
    started = time.monotonic()
    # the file's 2 workers, scaled up on `up` alone: `down --remove-orphans` must still
    # remove the third (Compose.down checks)
    compose("up", "-d", "--scale", f"pose_worker={WORKERS}", timeout_s=300)
    compose.timed("up_command_s", started)
    client = Api(f"http://{compose.env['COTRANSPORT_API_PUBLISH']}", compose.token)
    wait_for("the API's /healthz", client.alive, 120)
    compose.timed("up_to_healthz_s", started)
    wait_for(
        f"{WORKERS} pose workers in the API's pool",
        lambda: client.request("GET", "/workers")["count"] == WORKERS,
        120,
    )
    compose.timed("up_to_workers_live_s", started)
    run_id = client.request("POST", "/runs", {"algorithms": ["PO-HU"], "n_points": 20})["id"]
    assert client.wait_run(run_id, 120)["state"] == "finished"
    compose.timed("up_to_first_run_finished_s", started)
    return client


#: The packages of each role's extra (pyproject.toml), by the module they install.
ROLE_MODULES = ("torch", "mujoco", "fastapi", "matplotlib", "mcap", "foxglove", "pinocchio")
#: What each image holds of them: its role's extra only (Pinocchio is the tests' alone).
IMAGE_HOLDS = {
    "router": set(),
    "pose_worker": set(),
    "sim": {"mujoco"},
    "recorder": {"mcap"},
    "viz": {"foxglove"},
    "predictor": {"torch"},
    "planner": {"torch", "fastapi", "matplotlib", "mcap"},
}


def test_images_run_unprivileged_and_hold_their_role_only(compose: Compose) -> None:
    for service in SERVICES:
        assert (
            compose.podman("image", "inspect", "--format", "{{.Config.User}}", image(service))
            == "cotransport"
        )
    probe = (
        "import importlib.util as u, shutil; "
        f"print(*[m for m in {ROLE_MODULES!r} if u.find_spec(m)], shutil.which('gcc') is None)"
    )
    for service in SERVICES:
        out = compose.podman(
            "run", "--rm", "--entrypoint", "python", image(service), "-c", probe
        ).split()
        assert out[-1] == "True", f"{service}: a compiler"
        assert set(out[:-1]) == IMAGE_HOLDS[service], f"{service}: {out[:-1]}"


def test_the_live_view_draws_a_run_in_foxglove(compose: Compose, api: Api) -> None:
    """The viz container, reached as Foxglove reaches it (its published port, the SDK's
    subprotocol), serves the robot's model and its links while a run goes."""
    client = FoxgloveClient(int(compose.env["COTRANSPORT_VIZ_PUBLISH"].rsplit(":", 1)[1]))
    try:
        assert client.pump_until(lambda: "/robot_description" in client.topics(), 30)
        run_id = api.request("POST", "/runs", {"algorithms": ["PO-HU"], "n_points": 20})["id"]
        links = f"cotransport/{ROBOT}/state/links"
        assert client.pump_until(lambda: len(client.messages[links]) >= 10, 120)
        assert api.wait_run(run_id, 120)["state"] == "finished"
    finally:
        client.close()
    assert client.topics()[links]["schemaName"] == "foxglove.FrameTransforms"


def test_the_live_view_speaks_the_older_subprotocol(compose: Compose, api: Api) -> None:
    """Its second published port, as Lichtblick reaches it: Foxglove's reference client of
    ``foxglove.websocket.v1`` sees the model file and the links while a run goes."""
    client = ReferenceV1Client(int(compose.env["COTRANSPORT_VIZ_V1_PUBLISH"].rsplit(":", 1)[1]))
    links = f"cotransport/{ROBOT}/state/links"
    try:
        assert client.pump_until(lambda: "/robot_description" in client.parameters, 30)
        run_id = api.request("POST", "/runs", {"algorithms": ["PO-HU"], "n_points": 20})["id"]
        assert client.pump_until(lambda: len(client.messages[links]) >= 10, 120), client.errors
        assert api.wait_run(run_id, 120)["state"] == "finished"
    finally:
        client.close()
    assert client.topics()[links]["schemaName"] == "foxglove.FrameTransforms"
    assert client.errors == []


def test_bad_settings_are_refused_at_start(compose: Compose) -> None:
    argv = ["podman", "run", "--rm", "-e", "COTRANSPORT_ZENOH_CONNECT=tcp/router",
            image("pose_worker")]  # fmt: skip
    proc = run(argv, compose.env, timeout_s=120, check=False)
    assert proc.returncode == 2
    assert "refusing to start: COTRANSPORT_ZENOH_CONNECT" in proc.stderr
    # the planner's API on 0.0.0.0 without a token, or with its file missing
    serve = ["serve", "--connect", "tcp/127.0.0.1:7447"]
    for env in ([], ["-e", "COTRANSPORT_API_TOKEN_FILE=/run/secrets/api_token"]):
        proc = run(["podman", "run", "--rm", *env, image("planner"), *serve],
                   compose.env, timeout_s=120, check=False)  # fmt: skip
        assert proc.returncode == 2
        assert "COTRANSPORT_API_TOKEN" in proc.stderr
    assert "COTRANSPORT_API_TOKEN_FILE: /run/secrets/api_token cannot be read" in proc.stderr


def test_the_token_is_a_secret(compose: Compose, api: Api) -> None:
    """The API took its token from the secret's file (the `api` fixture used it); it is in
    neither what compose prints of the configuration nor the container's environment."""
    assert compose.token not in compose("config")
    planner = compose.containers("planner")[0]
    environment = compose.podman("inspect", "--format", "{{json .Config.Env}}", planner)
    assert compose.token not in environment
    assert "COTRANSPORT_API_TOKEN_FILE=/run/secrets/api_token" in environment
    assert api.request("GET", "/workers")["count"] == WORKERS


def test_every_service_passes_its_healthcheck(compose: Compose, api: Api) -> None:
    """podman < 4.6 runs no healthchecks by itself (no systemd timers): run each once."""
    names = compose.containers()
    assert len(names) == len(SERVICES) - 1 + WORKERS

    def healthy(name: str) -> bool:
        check = run(["podman", "healthcheck", "run", name], compose.env, 60, check=False)
        return check.returncode == 0

    for name in names:
        wait_for(f"{name}'s healthcheck", lambda: healthy(name), 60, 0.5)  # noqa: B023


def test_the_api_needs_its_token(api: Api) -> None:
    assert api.alive()  # /healthz is open
    for token in (None, "wrong-token-0123456789"):
        with pytest.raises(ApiError) as info:
            api.request("GET", "/runs", token=token)
        assert info.value.status == 401


def test_an_experiment_over_the_api(compose: Compose, api: Api, tmp_path: Path) -> None:
    started = time.monotonic()
    run = api.wait_run(submit(api, algorithms=["PO-HU", "NPO-HU"], n_points=150), 300)
    compose.timed("experiment_2x149_steps_s", started)
    assert run["state"] == "finished", run.get("error")
    assert run["progress"]["steps_done"] == run["progress"]["steps_total"] == 2 * 149
    for trial in run["trials"]:
        spec = {"variant": trial["algorithm"], "n_points": 150}
        expected = in_process_cost(spec)
        assert abs(trial["cost_total"] - expected) <= 1e-9 * expected
    compose.timings["experiment_deadline_misses"] = sum(t["deadline_misses"] for t in run["trials"])
    names = {a["name"] for a in api.request("GET", f"/runs/{run['id']}/artifacts")["artifacts"]}
    assert {"results.csv", "steps.csv", "paths.png", "recording.mcap"} <= names
    steps = step_sources(
        api.request("GET", f"/runs/{run['id']}/artifacts/recording.mcap"), tmp_path, ROBOT
    )
    assert len(steps) == 149  # both trials step together, as one batch of two lanes
    workers = {w["id"] for w in api.request("GET", "/workers")["workers"]}
    assert len(workers) == WORKERS
    # a step's 12 PO-HU candidates go to one worker, the workers taking turns; NPO-HU's θ₀
    # alone is the planner's; a part late past the deadline (a loaded machine) is scored in
    # the planner too, and a worker late twice is left out for a second: every worker takes
    # part, in a share the machine's load decides
    assert all(sources <= workers | {"local"} for _, _, sources in steps)
    for worker in workers:
        assert any(worker in sources for _, _, sources in steps), worker
    compose.timings["experiment_steps_of_the_least_used_worker"] = min(
        sum(worker in sources for _, _, sources in steps) for worker in workers
    )
    compose.timings["experiment_steps_with_a_local_part"] = sum(
        "local" in sources for _, _, sources in steps
    )


def test_a_worker_killed_mid_run(compose: Compose, api: Api, tmp_path: Path) -> None:
    victim = compose.containers("pose_worker")[1]
    victim_id = compose.podman("inspect", "--format", "{{.Config.Hostname}}", victim) + "-1"
    assert victim_id in {w["id"] for w in api.request("GET", "/workers")["workers"]}
    # on the wall clock (15 s), so that the kill falls inside the run whatever the speed
    run_id = submit(api, algorithms=["PO-HU"], clock="realtime", n_points=150)
    wait_for(
        "the run to be 30 steps in",
        lambda: api.request("GET", f"/runs/{run_id}")["progress"]["steps_done"] >= 30,
        120,
    )
    compose.podman("kill", "--signal", "KILL", victim)
    killed_ns = time.time_ns()  # the victim is dead by now
    started = time.monotonic()
    run = api.wait_run(run_id, 300)
    compose.timed("run_end_after_worker_kill_s", started)
    assert run["state"] == "finished", run.get("error")
    trial = run["trials"][0]
    assert run["progress"]["steps_done"] == 149
    # on the wall clock a period of a loaded machine may run without a fresh command, which
    # changes C_total: that who scored never does is tests/stack's kill test's (lockstep)
    compose.timings["worker_kill_run_deadline_misses"] = trial["deadline_misses"]
    steps = step_sources(
        api.request("GET", f"/runs/{run_id}/artifacts/recording.mcap"), tmp_path, ROBOT
    )
    assert len(steps) == 149
    assert any(victim_id in sources for t, _, sources in steps if t < killed_ns)
    # a reply the victim sent before it died may still complete the step in flight; two
    # periods later nothing of it can arrive
    after = [sources for t, _, sources in steps if t > killed_ns + 200_000_000]
    assert len(after) > 50  # about 11 s of the run were left
    assert all(victim_id not in sources for sources in after)
    assert victim_id not in {w["id"] for w in api.request("GET", "/workers")["workers"]}
    # `restart: unless-stopped` leaves a container stopped by hand alone; start it again
    compose.podman("start", victim)
    wait_for(
        "the worker to rejoin",
        lambda: api.request("GET", "/workers")["count"] == WORKERS,
        60,
    )


def test_the_recorder_file_and_sigterm_everywhere(compose: Compose, api: Api) -> None:
    """`stop` sends SIGTERM: every service must exit by itself (0), not by the SIGKILL that
    follows the grace period (137); the recorder then closes its file."""
    started = time.monotonic()
    compose("stop", timeout_s=300)
    compose.timed("stop_all_s", started)
    # podman-compose stops the file's replicas only (2): the one `up --scale` added is
    # stopped by podman, with the same SIGTERM (docs/deploy.md: scale in .env instead)
    for name in compose.containers():
        compose.podman("stop", "-t", "10", name)
    for name in compose.containers(all_states=True):
        code = compose.podman("inspect", "--format", "{{.State.ExitCode}}", name)
        assert code == "0", f"{name} exited with {code} on SIGTERM"
    # podman 4.3 cannot `cp` out of a stopped container's volume: read the volume itself
    volume = f"{compose.project}_recordings"
    folder = Path(compose.podman("volume", "inspect", "--format", "{{.Mountpoint}}", volume))
    files = sorted(folder.glob(f"{ROBOT}-*.mcap"))
    assert len(files) == 1
    messages = read_messages(files[0])  # a complete, indexed file
    topics = {m.topic for m in messages}
    assert {f"cotransport/{ROBOT}/{k}" for k in ("state", "command", "events")} <= topics
    finished = [
        m for m in messages
        if m.topic.endswith("/events") and m.json()["kind"] == "finished"
    ]  # fmt: skip
    assert len(finished) >= 3  # the first command's run, the experiment (one batch), the fault run
