"""The MLflow dashboard of a real sweep, in headless Chromium: ``platform/start_mlflow_server.sh``
serves a store that a two-cell sweep filled; the experiment page lists the parent run with its
children folded under it, and the compare view shows ``eval/safety_rate`` for each method.

Needs Debian's Chromium (``apt-get install chromium``; ``.ci/run`` installs it), driven by
Playwright with ``executable_path`` (Playwright's own browser download cannot work here).
Screenshots: ``experiment.png`` and ``compare.png`` in the test's ``tmp_path``."""

from __future__ import annotations

from pathlib import Path

import pytest
from mlflow import MlflowClient
from playwright.sync_api import Browser, Page, expect, sync_playwright

from jobs.experiment import load_experiment
from jobs.sweep import PARENT, sweep
from stlmarl.tracking import compare_page, experiment_page
from tests.jobs.experiments import tiny_experiment

from .servers import free_port, mlflow_env, serving

CHROMIUM = Path("/usr/bin/chromium")
#: no connections out of this closed network (else Chromium retries Google's hosts at every start)
QUIET = ["--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TIMEOUT_MS = 60_000  # the UI's first load on a busy 2-core machine
expect.set_options(timeout=TIMEOUT_MS)

#: one row of the compare view's metrics grid (react-virtualized: a grid of names, then a grid
#: of values whose cells share their row's ``top``), left to right
METRIC_ROW_JS = """(name) => {
  const link = [...document.querySelectorAll('a')].find(a => a.textContent.trim() === name);
  const top = link.parentElement.style.top;
  const grids = [...document.querySelectorAll('[role=grid]')];
  const values = grids[grids.indexOf(link.closest('[role=grid]')) + 1];
  const cells = [...values.querySelectorAll('div')].filter(d => d.style.top === top);
  cells.sort((a, b) => parseFloat(a.style.left) - parseFloat(b.style.left));
  return cells.map(d => d.textContent.trim());
}"""


@pytest.fixture(scope="module")
def browser() -> Browser:
    if not CHROMIUM.exists():
        pytest.fail(f"no {CHROMIUM}: install Debian's Chromium (apt-get install chromium), as .ci/run does")
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=QUIET)
        yield chromium
        chromium.close()


@pytest.fixture
def swept(ray_session, tmp_path, monkeypatch) -> tuple[str, list]:
    """A store filled by a two-cell sweep (STL-guided and MAPPO, 256 env steps): its URI and runs."""
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    monkeypatch.chdir(tmp_path)
    sweep(load_experiment(tiny_experiment(tmp_path, "dashboard", checkpoint_every=1)), uri=store)
    client = MlflowClient(store)
    return store, client.search_runs([client.get_experiment_by_name("simple_coordination2").experiment_id])


@pytest.fixture
def ui(swept, tmp_path) -> str:
    port = free_port()
    env = mlflow_env(port, swept[0], tmp_path / "artifacts")
    with serving("start_mlflow_server.sh", env, port, tmp_path / "server.log", group_first=True):
        yield f"http://127.0.0.1:{port}"


def new_page(browser: Browser) -> Page:
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    page.set_default_timeout(TIMEOUT_MS)
    return page


def run_name_cell(page: Page, run_id: str):
    """The "Run Name" cell of a run's row in the runs table (an AG Grid; rows keyed by run id)."""
    return page.locator(f'[role=row][row-id="{run_id}"] [col-id="attributes.`Run Name`"]')


@pytest.mark.slow
def test_the_dashboard_lists_the_sweep_and_compares_its_safety_rates(swept, ui, browser, tmp_path):
    _, runs = swept
    (parent,) = [r for r in runs if r.data.tags.get("role") == "sweep"]
    children = sorted((r for r in runs if r.data.tags.get(PARENT) == parent.info.run_id), key=lambda r: r.info.run_name)
    assert sorted(r.data.tags["method"] for r in children) == ["mappo", "stl_guided"]
    exp_id = parent.info.experiment_id

    page = new_page(browser)
    page.goto(experiment_page(ui, exp_id))
    expect(run_name_cell(page, parent.info.run_id).get_by_role("link")).to_have_text("dashboard")  # the sweep's name
    for child in children:  # folded under their parent
        expect(page.locator(f'[role=row][row-id="{child.info.run_id}"]')).to_have_count(0)
    run_name_cell(page, parent.info.run_id).locator("button").click()  # unfold
    for child in children:
        expect(run_name_cell(page, child.info.run_id).get_by_role("link")).to_have_text(child.info.run_name)
    page.screenshot(path=tmp_path / "experiment.png")

    page.goto(compare_page(ui, exp_id, [r.info.run_id for r in children]))
    expect(page.get_by_text(f"Comparing {len(children)} Runs")).to_be_visible()
    run_ids = page.locator("tr", has=page.get_by_text("Run ID:", exact=True)).locator("a")
    expect(run_ids).to_have_text([r.info.run_id for r in children])  # the columns, left to right
    metric = page.get_by_text("eval/safety_rate", exact=True)
    metric.wait_for()
    shown = page.evaluate(METRIC_ROW_JS, "eval/safety_rate")
    assert [float(v) for v in shown] == [round(r.data.metrics["eval/safety_rate"], 3) for r in children]
    metric.scroll_into_view_if_needed()
    page.screenshot(path=tmp_path / "compare.png")
    page.close()
