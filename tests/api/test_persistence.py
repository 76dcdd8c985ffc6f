"""Runs survive a restart of the API: finished results stay, running runs become
``interrupted`` (their recording repaired), queued runs are executed after all."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import httpx

from cotransport.apps.stack import Stack
from cotransport.runtime.recording import read_messages

from .helpers import SHORT, ApiServer

ROBOT = "persist0"


def server(stack: Stack, data: Path, name: str) -> ApiServer:
    api = ApiServer(
        stack.endpoint, data, data.parent / f"{name}.log", env={"COTRANSPORT_SIM_ROBOT": ROBOT}
    )
    api.wait_ready(workers=2)
    return api


def test_kill_9_of_the_api_loses_no_finished_result(stack: Stack, tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = server(stack, data, "first")
    done = first.submit(algorithms=["PO-HU", "NPO-HU"], trials=2, n_points=SHORT)
    before = first.wait(done)
    assert before["state"] == "finished"
    cut = first.submit(algorithms=["PO-HU"], clock="realtime", n_points=100, recording=True)
    waiting = first.submit(algorithms=["NPO-HU"], n_points=SHORT)
    first.wait(cut, lambda r: r["state"] == "running" and r["progress"]["steps_done"] >= 10)
    assert first.stop(signal.SIGKILL) == -signal.SIGKILL

    second = server(stack, data, "second")
    try:
        after = second.run(done)
        assert after == before  # every field, results included
        interrupted = second.run(cut)
        assert interrupted["state"] == "interrupted"
        assert interrupted["finished_at"] is not None
        assert interrupted["trials"] == []
        # its recording ends where the API died, and is a complete file again
        response = second.client.get(f"/runs/{cut}/artifacts/recording.mcap")
        assert response.status_code == 200
        path = tmp_path / "cut.mcap"
        path.write_bytes(response.content)
        states = [m for m in read_messages(path) if m.topic == f"cotransport/{ROBOT}/state"]
        assert len(states) >= 5
        # the run queued behind it runs now
        resumed = second.wait(waiting)
        assert resumed["state"] == "finished"
        assert resumed["results"][0]["n"] == 1
        assert second.client.post(f"/runs/{cut}/cancel").status_code == 409
    finally:
        second.stop()


def follow(base_url: str, run_id: str, reading: threading.Event) -> None:
    """Read a run's event stream until the server ends or cuts it (``reading`` set at its
    first line)."""
    with httpx.Client(base_url=base_url, timeout=60.0) as client:
        try:
            with client.stream("GET", f"/runs/{run_id}/events") as response:
                for _ in response.iter_lines():
                    reading.set()
        except httpx.HTTPError:
            pass  # cut by the stopping server


def test_stopping_the_api_interrupts_the_run_in_progress(stack: Stack, tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = server(stack, data, "first")
    run_id = first.submit(algorithms=["PO-HU"], clock="realtime", n_points=200)
    first.wait(run_id, lambda r: r["progress"]["steps_done"] >= 5)
    reading = threading.Event()
    follower = threading.Thread(target=follow, args=(first.base_url, run_id, reading), daemon=True)
    follower.start()  # an open event stream does not hold the stop up
    assert reading.wait(30)
    assert first.stop(signal.SIGTERM, timeout_s=30.0) == 0  # at its next control step
    follower.join(10)
    assert not follower.is_alive()

    second = server(stack, data, "second")
    try:
        run = second.run(run_id)
        assert run["state"] == "interrupted"
        assert 5 <= run["progress"]["steps_done"] < 199
        listed = second.client.get("/runs", params={"state": "interrupted"}).json()
        assert [r["id"] for r in listed["runs"]] == [run_id]
    finally:
        second.stop()
