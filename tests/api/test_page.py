"""The API's page at ``/`` in headless Chromium, against the API process and a real stack: a
run started from the form and followed to 100 %, its table, figures and files; a run
cancelled; the lists newest first; a small Table I from its form; the API's 422 next to the
field; the token kept in the page only; and pages of other origins, which the request guard
and the browser keep from starting anything."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

from cotransport.apps.stack import Stack
from headless import chromium

from .helpers import ApiServer

#: A name of no site that the browser resolves to loopback, as a rebound DNS name would.
EVIL = "evil.example"
WAIT_MS = 60_000  # bounds a hang only: every wait below is for an event on the page
TOKEN = "page-test-token-0123456789"


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with chromium([f"--host-resolver-rules=MAP {EVIL} 127.0.0.1"]) as running:
        yield running


def open_page(browser: Browser, url: str) -> tuple[Page, list[str]]:
    """A new context's page at ``url``; the script errors it logs, in a list (not the HTTP
    errors the console also reports: the tests check those they cause)."""
    context = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    context.set_default_timeout(WAIT_MS)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on(
        "console",
        lambda m: (
            errors.append(m.text)
            if m.type == "error" and not m.text.startswith("Failed to load resource")
            else None
        ),
    )
    page.goto(url)
    return page, errors


@pytest.fixture
def page(browser: Browser, api: ApiServer) -> Iterator[Page]:
    page, errors = open_page(browser, f"{api.base_url}/")
    page.wait_for_selector("#run-form .field")  # the form, built from the OpenAPI document
    yield page
    page.context.close()
    assert errors == []


def until(page: Page, condition: str) -> None:
    """Until ``condition`` (a JavaScript expression) holds on the page: a function, so that
    the page's policy, which forbids evaluating strings, does not apply to it. A timeout
    says what the page showed."""
    try:
        page.wait_for_function(f"() => {condition}")
    except PlaywrightTimeoutError as error:
        shown = page.evaluate(
            "() => [...document.querySelectorAll('.job')].map(j => j.id + ' ' + j.dataset.state"
            " + ' ' + j.querySelector('.percent').textContent).join('; ')"
            " + ' | ' + document.getElementById('status').textContent"
        )
        raise AssertionError(f"{condition}: not on the page, which shows {shown}") from error


def figures_shown(run_id: str) -> str:
    return (
        f"[...document.querySelectorAll('#job-{run_id} .figures img')]"
        ".filter(i => i.complete && i.naturalWidth > 0).length === 2"
    )


def schema_of(api: ApiServer, name: str) -> dict[str, Any]:
    schema: dict[str, Any] = api.client.get("/openapi.json").json()["components"]["schemas"][name]
    return schema


def job(page: Page, run_id: str) -> Any:
    return page.locator(f"#job-{run_id}")


def submitted(page: Page, form: str) -> str:
    """Submit ``form``; the id of the run it started (the form names it)."""
    before = page.locator(form).get_attribute("data-started")
    page.locator(f"{form} button[type=submit]").click()
    # an attribute not set is undefined in the page and None here: both read as null
    started = f"(document.querySelector('{form}').dataset.started ?? null)"
    until(page, f"{started} !== {json.dumps(before)}")
    return str(page.locator(form).get_attribute("data-started"))


def test_the_page_and_its_form_come_from_the_api(api: ApiServer, page: Page) -> None:
    response = api.client.get("/")
    assert response.headers["content-type"].startswith("text/html")
    policy = response.headers["content-security-policy"]
    for directive in ("script-src 'self'", "connect-src 'self'", "frame-ancestors 'none'"):
        assert directive in policy
    assert "unsafe" not in policy  # no inline script, no eval
    # what the API says is put on the page as text: no markup is ever parsed from it
    script = api.client.get("/page.js").text
    for sink in ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "eval("):
        assert sink not in script, sink
    # every field of RunCreate, in its order, with its limits as the schema states them
    properties = schema_of(api, "RunCreate")["properties"]
    names = page.locator("#run-form .fields > [data-field]").evaluate_all(
        "nodes => nodes.map(n => n.dataset.field)"
    )
    assert names == list(properties)
    trials = page.locator("#run-form input[name=trials]")
    assert trials.get_attribute("min") == str(int(properties["trials"]["minimum"]))
    assert trials.get_attribute("max") == str(int(properties["trials"]["maximum"]))
    options = page.locator("#run-form select[name=trajectory] option").all_text_contents()
    assert options[1:] == schema_of(api, "TrajectoryName")["enum"]
    # the experiment's form: the grid and the run's own fields, nested as the schema nests them
    experiment = page.locator("#experiment-form [data-field]").evaluate_all(
        "nodes => nodes.map(n => n.dataset.field)"
    )
    assert {"grid", "grid.trajectory", "run", "run.trials"} <= set(experiment)


def test_a_run_from_the_form_to_its_results(api: ApiServer, page: Page, tmp_path: Path) -> None:
    # a run on the 10 Hz wall clock lasts 3.9 s whatever the machine: progress in between
    page.select_option("#run-form select[name=clock]", "realtime")
    page.fill("#run-form input[name=n_points]", "40")
    page.check("#run-form input[name=algorithms][value=PO-HU]")
    page.check("#run-form input[name=recording]")
    page.evaluate(
        """() => { window.seen = [];  // every value the bars take, as the page sets them
        new MutationObserver((changes) => { for (const c of changes)
          if (c.target.tagName === "PROGRESS") window.seen.push(c.target.value); })
          .observe(document.getElementById("runs"),
                   { attributes: true, subtree: true, attributeFilter: ["value"] }); }"""
    )
    requested: list[str] = []
    page.on("request", lambda request: requested.append(request.url))
    run_id = submitted(page, "#run-form")
    item = job(page, run_id)
    until(page, f"document.querySelector('#job-{run_id} .percent')?.textContent === '100 %'")
    until(page, f"document.getElementById('job-{run_id}').dataset.state === 'finished'")
    seen = page.evaluate("window.seen")
    assert seen == sorted(seen), seen
    assert seen[-1] == 100, seen
    assert any(0 < value < 100 for value in seen), seen  # it moved on the way, over SSE
    assert f"{api.base_url}/runs/{run_id}/events" in requested

    run = api.run(run_id)
    config = {k: run["config"][k] for k in ("clock", "n_points", "algorithms", "recording")}
    assert config == {
        "clock": "realtime",
        "n_points": 40,
        "algorithms": ["PO-HU"],
        "recording": True,
    }
    # the table (the API's numbers) and the figures, inline
    until(page, figures_shown(run_id))
    cells = item.locator(".detail tbody tr").first.locator("td").all_text_contents()
    result = run["results"][0]
    assert cells[:3] == ["PO-HU", "1", f"{result['mean']:.3f}"]
    names = item.locator(".figures img").evaluate_all("imgs => imgs.map(i => i.dataset.name)")
    assert names == ["paths.png", "cost.png"]
    links = item.locator(".links a").all_text_contents()
    assert {"results.csv", "trials.csv", "steps.csv", "recording.mcap"} <= set(links)
    with page.expect_download() as download:
        item.locator(".links a", has_text="results.csv").click()
    saved = tmp_path / "results.csv"
    download.value.save_as(saved)
    assert saved.read_text() == api.client.get(f"/runs/{run_id}/artifacts/results.csv").text


def test_a_run_is_cancelled_from_its_button(api: ApiServer, page: Page) -> None:
    earlier = api.submit(n_points=20, algorithms=["PO-HU"])  # listed below the one cancelled
    page.select_option("#run-form select[name=clock]", "realtime")  # 50 s if not cancelled
    page.fill("#run-form input[name=n_points]", "500")
    page.check("#run-form input[name=algorithms][value=NPO-HU]")
    run_id = submitted(page, "#run-form")
    item = job(page, run_id)
    until(  # running, and some steps done: cancelled mid-run
        page,
        f"document.getElementById('job-{run_id}')?.dataset.state === 'running'"
        f" && document.querySelector('#job-{run_id} progress').value > 0",
    )
    item.locator("button.cancel").click()
    until(page, f"document.getElementById('job-{run_id}').dataset.state === 'cancelled'")
    assert item.locator("button.cancel").is_hidden()
    run = api.run(run_id)
    assert run["state"] == "cancelled"
    assert 0 < run["progress"]["steps_done"] < run["progress"]["steps_total"]
    # newest first, as the API lists them
    listed = [r["id"] for r in api.client.get("/runs").json()["runs"]]
    assert listed.index(run_id) < listed.index(earlier)
    until(page, f"document.querySelectorAll('#runs > li').length === {len(listed)}")
    shown = page.locator("#runs > li").evaluate_all("items => items.map(i => i.id.slice(4))")
    assert shown == listed
    assert shown[0] == run_id


def test_an_experiment_from_the_form_to_its_table(api: ApiServer, page: Page) -> None:
    form = "#experiment-form"
    page.locator(form).evaluate("form => form.closest('details').open = true")
    page.check(f'{form} input[name="grid.trajectory"][value=A]')
    page.check(f'{form} input[name="grid.reference"][value=nominal]')
    page.fill(f'{form} input[name="grid.Q"]', "[1000]")
    page.fill(f'{form} input[name="grid.q"]', "[0.4, 0.7]")
    page.check(f'{form} input[name="run.algorithms"][value=PO-HU]')
    page.fill(f'{form} input[name="run.n_points"]', "20")
    experiment_id = submitted(page, form)
    item = job(page, experiment_id)
    until(page, f"document.getElementById('job-{experiment_id}')?.dataset.state === 'finished'")
    assert item.locator(".percent").text_content() == "100 %"
    experiment = api.client.get(f"/experiments/{experiment_id}").json()
    assert experiment["config"]["grid"] == {
        "trajectory": ["A"], "reference": ["nominal"], "Q": [1000.0], "q": [0.4, 0.7]}  # fmt: skip
    assert experiment["config"]["run"]["algorithms"] == ["PO-HU"]
    # Table I's rows (the API's), its figures inline, its files
    until(page, figures_shown(experiment_id))
    rows = item.locator(".detail tbody tr")
    assert rows.count() == len(experiment["table"]) == 4  # 2 cells × 2 accountings
    first = rows.first.locator("td").all_text_contents()
    row = experiment["table"][0]
    assert first[3:6] == [row["algorithm"], row["accounting"], f"{row['mean']:.3f}"]
    names = item.locator(".figures img").evaluate_all("imgs => imgs.map(i => i.dataset.name)")
    assert names == ["fig3_paths.png", "fig4_accumulated_cost.png"]
    links = item.locator(".links a").all_text_contents()
    assert {"table1.csv", "table1.md"} <= set(links)
    assert item.locator("button.cancel").is_hidden()


def test_a_bad_field_shows_the_apis_message(api: ApiServer, page: Page) -> None:
    before = api.client.get("/runs").json()["count"]
    experiments = api.client.get("/experiments").json()["count"]
    expected = api.client.post("/runs", json={"horizon": 0}).json()["detail"][0]["msg"]
    page.fill("#run-form input[name=horizon]", "0")  # below its minimum: the browser does not
    page.locator("#run-form button[type=submit]").click()  # stop it, the API answers
    error = page.locator('#run-form [data-error="horizon"]')
    error.wait_for()
    until(page, "document.querySelector('#run-form [data-error=\"horizon\"]').textContent")
    assert error.text_content() == expected
    assert page.locator('#run-form [data-field="horizon"]').get_attribute("class") == (
        "field invalid"
    )
    # nested: a field of the experiment's run
    expected = api.client.post("/experiments", json={"run": {"trials": 0}}).json()["detail"]
    page.locator("#experiment-form").evaluate("form => form.closest('details').open = true")
    page.fill('#experiment-form input[name="run.trials"]', "0")
    page.locator("#experiment-form button[type=submit]").click()
    until(
        page, "document.querySelector('#experiment-form [data-error=\"run.trials\"]').textContent"
    )
    shown = page.locator('#experiment-form [data-error="run.trials"]').text_content()
    assert shown == expected[0]["msg"]
    assert api.client.get("/runs").json()["count"] == before
    assert api.client.get("/experiments").json()["count"] == experiments


ATTACK = """<!doctype html><html><body><iframe name="sink"></iframe><script>
const api = "%(api)s", body = JSON.stringify({n_points: 20});
const tried = {};
async function attempt(name, request) {
  try { const r = await request(); tried[name] = `${r.type} ${r.status}`; }
  catch (error) { tried[name] = `refused: ${error.name}`; }
}
(async () => {
  await attempt("json", () => fetch(`${api}/runs`, {method: "POST", body,
    headers: {"Content-Type": "application/json"}}));
  await attempt("simple", () => fetch(`${api}/runs`, {method: "POST", body, mode: "no-cors",
    headers: {"Content-Type": "text/plain"}}));
  await attempt("cancel", () => fetch(`${api}/runs/0123456789abcdef/cancel`,
    {method: "POST", mode: "no-cors"}));
  const form = Object.assign(document.createElement("form"), {method: "POST",
    action: `${api}/runs`, enctype: "text/plain", target: "sink"});
  form.append(Object.assign(document.createElement("input"),  // a JSON body from a form
    {name: '{"n_points": 20, "x": "', value: '"}'}));
  document.body.append(form);
  await new Promise((done) => { document.querySelector("iframe").onload = done; form.submit(); });
  tried.form = "sent";
  window.tried = tried;
})();
</script></body></html>"""


class Site:
    """Another origin: a page of its own served on loopback from a thread of the test."""

    def __init__(self, html: str) -> None:
        body = html.encode()

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_a_page_of_another_origin_cannot_start_a_run(api: ApiServer, browser: Browser) -> None:
    before = api.client.get("/runs").json()["count"]
    site = Site(ATTACK % {"api": api.base_url})
    try:
        # another site, and another port of loopback itself: neither is the API's origin
        for origin in (f"http://{EVIL}:{site.port}", f"http://127.0.0.1:{site.port}"):
            page, _ = open_page(browser, f"{origin}/")
            until(page, "window.tried !== undefined")
            tried = page.evaluate("window.tried")
            page.context.close()
            # the JSON request needs the API's consent first (CORS), which it never gives;
            # the others reach it and are refused by the guard (403 or 415), opaque to the page
            assert tried["json"] == "refused: TypeError", (origin, tried)
            assert tried["simple"] == tried["cancel"] == "opaque 0", (origin, tried)
            assert tried["form"] == "sent"
        # the rebound name on the API's own port: a page of "its origin", refused by Host
        page, _ = open_page(browser, f"http://{EVIL}:{api.port}/")
        assert "COTRANSPORT_ALLOWED_HOSTS" in str(page.text_content("body"))
        page.context.close()
    finally:
        site.close()
    assert api.client.get("/runs").json()["count"] == before  # nothing was queued


@pytest.fixture(scope="module")
def token_api(stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ApiServer]:
    data = tmp_path_factory.mktemp("api-token")
    server = ApiServer(stack.endpoint, data, data / "api.log", env={
        "COTRANSPORT_API_TOKEN": TOKEN})  # fmt: skip
    server.client.headers["Authorization"] = f"Bearer {TOKEN}"
    server.wait_ready(workers=2)
    yield server
    server.stop()


def test_the_token_is_asked_for_and_kept_in_the_page(
    token_api: ApiServer, browser: Browser
) -> None:
    # the page's files hold no data: served without the token; nothing else is
    for path in ("/", "/page.js", "/page.css"):
        assert httpx.get(f"{token_api.base_url}{path}").status_code == 200
    for path in ("/openapi.json", "/runs", "/experiments"):
        assert httpx.get(f"{token_api.base_url}{path}").status_code == 401
    run_id = token_api.submit(n_points=20, algorithms=["PO-HU"])  # the page will show it
    assert token_api.wait(run_id)["state"] == "finished"
    page, errors = open_page(browser, f"{token_api.base_url}/")
    page.wait_for_selector("#token-form:not([hidden])")
    assert page.locator("#main").is_hidden()
    page.fill("#token", "not-the-token-0123456789")
    page.locator("#token-form button").click()
    until(page, "document.getElementById('token-error').textContent !== ''")
    page.fill("#token", TOKEN)
    page.locator("#token-form button").click()
    page.wait_for_selector("#run-form .field")
    item = job(page, run_id)
    item.wait_for()
    assert item.get_attribute("data-state") == "finished"
    item.locator("button.toggle").click()  # the figures need the token: fetched with it
    until(page, figures_shown(run_id))
    kept = page.evaluate(
        """() => ({storage: localStorage.length + sessionStorage.length, cookie: document.cookie,
        url: location.href, input: document.getElementById("token").value})"""
    )
    assert kept == {"storage": 0, "cookie": "", "url": f"{token_api.base_url}/", "input": ""}
    assert page.context.cookies() == []
    page.reload()  # gone with the page
    page.wait_for_selector("#token-form:not([hidden])")
    page.context.close()
    assert errors == []
