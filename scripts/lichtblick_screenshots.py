"""Lichtblick's web app, built from its repository, on a live run and on its recording, in
headless Chromium: checks that the 3D panel draws the robot and takes the screenshots of the
docs (docs/lichtblick-live.png, docs/lichtblick-recording.png).

A manual step (the build takes minutes and over a GB; README, "Watch a run", says how to make
it): ``.venv/bin/python scripts/lichtblick_screenshots.py --build DIR`` with DIR the build's
``web/.webpack``. It starts a local stack with the live view and the API, serves the build
(with ``services/viz/foxglove-layout.json`` as its default layout) and the run's
``recording.mcap`` from one loopback port, opens Lichtblick on the view's port of
``foxglove.websocket.v1`` while a run on the wall clock goes, then on the recording. The 3D
panel must draw the robot: the panel's pixels are read back with the robot's model hidden and
shown, at the same moment of the recording, and must differ over a region of the robot's size
(:func:`robot_drawn`); it exits 1 if they do not. About 2 minutes.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the tests' Chromium and API process

from playwright.sync_api import Browser, Page  # noqa: E402

from api.helpers import ApiServer  # noqa: E402
from cotransport.apps.stack import free_port, local_stack  # noqa: E402
from cotransport.runtime.recording import read_messages  # noqa: E402
from headless import chromium  # noqa: E402

LAYOUT = REPO / "services" / "viz" / "foxglove-layout.json"
PLACEHOLDER = b"/*LICHTBLICK_SUITE_DEFAULT_LAYOUT_PLACEHOLDER*/"
#: A run long enough to be caught live on the 10 Hz wall clock (30 s).
#: The paper's random sampling spreads the candidates' EE poses (with the null space's, they
#: keep the EE where it is, and are drawn on top of one another).
RUN = {
    "algorithms": ["PO-HU"],
    "clock": "realtime",
    "n_points": 300,
    "recording": True,
    "sampling": "random",
}
WAIT_MS = 120_000
#: The robot drawn: at least this share of the 3D panel's pixels changes when its model is
#: shown (the Fetch at the layout's camera distance covers several per cent of it).
ROBOT_SHARE = 0.02


class BuildHandler(SimpleHTTPRequestHandler):
    """The build's files (index.html with the layout), ``/recording.mcap``, and byte ranges
    of them, which Lichtblick reads an indexed MCAP file by."""

    def __init__(self, *args: Any, index: bytes, recording: Path, **kwargs: Any) -> None:
        self.index, self.recording = index, recording
        super().__init__(*args, **kwargs)

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._send(self.index, "text/html; charset=utf-8")
        elif path == "/recording.mcap" and self.recording.is_file():
            self._send(self.recording.read_bytes(), "application/octet-stream")
        else:
            super().do_GET()

    def _send(self, body: bytes, media_type: str) -> None:
        start, end = 0, len(body) - 1
        ranged = self.headers.get("Range", "").removeprefix("bytes=")
        if ranged and "," not in ranged:
            first, _, last = ranged.partition("-")
            start = int(first) if first else len(body) - int(last)
            end = min(int(last), end) if first and last else end
        self.send_response(206 if ranged else 200)
        self.send_header("Content-Type", media_type)
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(end - start + 1))
        if ranged:
            self.send_header("Content-Range", f"bytes {start}-{end}/{len(body)}")
        self.end_headers()
        self.wfile.write(body[start : end + 1])

    def log_message(self, *args: Any) -> None:
        pass


@contextlib.contextmanager
def serve_build(build: Path, recording: Path, layout: dict[str, Any]) -> Iterator[str]:
    """The build on a loopback port of its own, ``layout`` its default."""
    index = (build / "index.html").read_bytes()
    assert PLACEHOLDER in index, f"{build}/index.html has no default-layout placeholder"
    index = index.replace(PLACEHOLDER, json.dumps(layout).encode())
    handler = partial(BuildHandler, directory=str(build), index=index, recording=recording)
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def open_lichtblick(browser: Browser, url: str) -> Page:
    """A new profile's Lichtblick at ``url`` (its default layout, no stored one), with the
    left sidebar closed and the 3D panel's canvas on the page."""
    context = browser.new_context(viewport={"width": 1600, "height": 900})
    context.set_default_timeout(WAIT_MS)
    page = context.new_page()
    page.goto(url)
    page.wait_for_selector("canvas")
    page.get_by_test_id("sidebar-close-left").click()
    return page


def still_panel(page: Page, timeout_s: float = 60.0) -> np.ndarray:
    """The 3D panel's pixels (RGB), read back from the page once two readings in a row are
    the same: the scene of a paused recording has been drawn."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        image = matplotlib.image.imread(
            io.BytesIO(page.locator("canvas").first.screenshot()), format="png"
        )
        now = np.asarray(image)[..., :3]
        if last is not None and now.shape == last.shape and np.array_equal(now, last):
            return now
        last = now
        time.sleep(0.5)  # between two readings; the wait itself is for equal ones
    raise TimeoutError("the 3D panel did not come to rest")


def robot_share(shown: np.ndarray, hidden: np.ndarray) -> float:
    """The share of the panel's pixels that the robot's model changes."""
    changed = np.abs(shown.astype(float) - hidden.astype(float)).max(axis=-1) > 0.1
    return float(changed.mean())


def layout(robot_visible: bool) -> dict[str, Any]:
    """The shipped layout, with the robot's model shown or hidden."""
    data: dict[str, Any] = json.loads(LAYOUT.read_text())
    data["configById"]["3D!fetch"]["topics"]["/robot_description"]["visible"] = robot_visible
    return data


def rfc3339(ns: int) -> str:
    seconds, rest = divmod(ns, 10**9)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(seconds)) + f".{rest:09d}Z"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--build", type=Path, required=True, help="Lichtblick's web/.webpack")
    parser.add_argument("--out", type=Path, default=REPO / "docs")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    live_png, recording_png = (
        args.out / "lichtblick-live.png",
        args.out / "lichtblick-recording.png",
    )
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        recording = work / "recording.mcap"
        sdk_port, v1_port = free_port(), free_port()
        with (
            local_stack(work / "logs", workers=2, viz_port=sdk_port, viz_v1_port=v1_port) as stack,
            serve_build(args.build, recording, layout(True)) as site,
            serve_build(args.build, recording, layout(False)) as site_hidden,
            chromium(["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]) as browser,
        ):
            api = ApiServer(stack.endpoint, work / "api", work / "api.log")
            try:
                api.wait_ready(workers=2)
                # live, through the view's port of foxglove.websocket.v1
                page = open_lichtblick(
                    browser, f"{site}/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:{v1_port}"
                )
                run_id = api.submit(**RUN)
                api.wait(run_id, lambda r: r["progress"]["steps_done"] >= RUN["n_points"] // 2)
                page.screenshot(path=str(live_png))
                page.context.close()
                run = api.wait(run_id)
                assert run["state"] == "finished", run
                recording.write_bytes(
                    api.client.get(f"/runs/{run_id}/artifacts/recording.mcap").content
                )
            finally:
                api.stop()
            # the recording, paused mid-run, with the robot's model hidden, then shown
            messages = read_messages(recording)
            middle = rfc3339((messages[0].log_time_ns + messages[-1].log_time_ns) // 2)

            def at_middle(site: str) -> str:
                return f"{site}/?ds=remote-file&ds.url={site}/recording.mcap&time={middle}"

            hidden_page = open_lichtblick(browser, at_middle(site_hidden))
            hidden = still_panel(hidden_page)
            hidden_page.context.close()
            page = open_lichtblick(browser, at_middle(site))
            shown = still_panel(page)
            page.screenshot(path=str(recording_png))
            page.context.close()
    share = robot_share(shown, hidden)
    print(
        f"wrote {live_png} and {recording_png}; the robot's model changes {share:.1%} of "
        f"the 3D panel (at least {ROBOT_SHARE:.0%} wanted)"
    )
    return 0 if share >= ROBOT_SHARE else 1


if __name__ == "__main__":
    raise SystemExit(main())
