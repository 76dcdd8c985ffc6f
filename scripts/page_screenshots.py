"""The API's page in headless Chromium on a local stack: the screenshots of the docs
(docs/page-error.png: the API's 422 next to the field; docs/page-running.png: a run started
from the form, under way; docs/page-results.png: its results and those of a small Table I
started from the experiment's form, figures inline).

Run: ``.venv/bin/python scripts/page_screenshots.py [--out docs]`` (about 1 minute).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the tests' Chromium and API process

from api.helpers import ApiServer  # noqa: E402
from cotransport.apps.stack import local_stack  # noqa: E402
from headless import chromium  # noqa: E402

#: A small grid, as typed in the experiment's form: one cell of Table I, two algorithms,
#: three trials each.
EXPERIMENT = {
    "grid.Q": "[1000]",
    "grid.q": "[0.4]",
    "run.trials": "3",
    "run.n_points": "60",
}
EXPERIMENT_CHOICES = {
    "grid.trajectory": ["A"],
    "grid.reference": ["nominal"],
    "run.algorithms": ["PO-HU", "NPO-HU"],
}
WAIT_MS = 180_000


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        with local_stack(work / "logs", workers=2) as stack, chromium() as browser:
            api = ApiServer(stack.endpoint, work / "api", work / "api.log")
            try:
                api.wait_ready(workers=2)
                context = browser.new_context(viewport={"width": 1280, "height": 1000})
                context.set_default_timeout(WAIT_MS)
                page = context.new_page()
                page.goto(f"{api.base_url}/")
                page.wait_for_selector("#run-form .field")
                form = "#experiment-form"
                page.locator(form).evaluate("f => f.closest('details').open = true")
                for name, values in EXPERIMENT_CHOICES.items():
                    for value in values:
                        page.check(f'{form} input[name="{name}"][value="{value}"]')
                for name, text in EXPERIMENT.items():
                    page.fill(f'{form} input[name="{name}"]', text)
                page.locator(f"{form} button[type=submit]").click()
                page.wait_for_function(f"() => document.querySelector('{form}').dataset.started")
                experiment = page.locator(form).get_attribute("data-started")
                page.locator(form).evaluate("f => f.closest('details').open = false")
                page.wait_for_function(  # its results open by themselves: closed for now
                    f"() => document.querySelector('#job-{experiment} .figures img')"
                )
                page.locator(f"#job-{experiment} button.toggle").click()
                page.select_option("#run-form select[name=clock]", "realtime")
                page.fill("#run-form input[name=n_points]", "200")
                page.check("#run-form input[name=algorithms][value=PO-HU]")
                page.check("#run-form input[name=algorithms][value=NPO-HU]")
                page.fill("#run-form input[name=horizon]", "0")  # the API's 422, shown
                page.locator("#run-form button[type=submit]").click()
                page.wait_for_function(
                    "() => document.querySelector('#run-form [data-error=\"horizon\"]').textContent"
                )
                page.locator("#run-form").screenshot(path=str(args.out / "page-error.png"))
                page.fill("#run-form input[name=horizon]", "")
                page.locator("#run-form button[type=submit]").click()
                page.wait_for_function("() => document.querySelector('#run-form').dataset.started")
                run_id = page.locator("#run-form").get_attribute("data-started")
                page.wait_for_function(
                    f"() => document.querySelector('#job-{run_id} progress')?.value >= 30"
                )
                page.screenshot(path=str(args.out / "page-running.png"), full_page=True)
                page.wait_for_function(  # the run's results open as it ends
                    f"() => document.getElementById('job-{run_id}')?.dataset.state === 'finished'"
                )
                page.locator("#run-form").evaluate("f => f.closest('details').open = false")
                page.locator(f"#job-{experiment} button.toggle").click()
                page.wait_for_function(
                    "() => [...document.querySelectorAll('.figures img')]"
                    ".filter(i => i.complete && i.naturalWidth > 0).length === 4"
                )
                page.screenshot(path=str(args.out / "page-results.png"), full_page=True)
                context.close()
            finally:
                api.stop()
    print(f"wrote page-error.png, page-running.png and page-results.png in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
