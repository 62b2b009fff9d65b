"""The docs site: ``mkdocs build --strict`` passes (every link, every API page from its
docstrings), and the tutorials run as written."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SPEC_TUTORIAL = ROOT / "docs" / "tutorials" / "write-your-own-spec.md"
SCENARIO_TUTORIAL = ROOT / "docs" / "tutorials" / "add-your-own-scenario.md"


def blocks(page: Path) -> list[tuple[str, str, str]]:
    """The fenced code blocks of ``page``: (language, title, text), in order."""
    found = re.finditer(r'```(\w+)(?: title="([^"]+)")?\n(.*?)```', page.read_text(), re.S)
    return [(m.group(1), m.group(2) or "", m.group(3)) for m in found]


def run(command: list[str], cwd: Path, timeout: int) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in {"RAY_ADDRESS", "MLFLOW_TRACKING_URI"}}
    env["PYTHONPATH"] = str(ROOT)
    env["NO_MKDOCS_2_WARNING"] = "1"
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False)


def test_the_docs_site_builds_strictly(tmp_path):
    result = run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")], ROOT, 300)
    assert result.returncode == 0, result.stdout + result.stderr
    api = (tmp_path / "site" / "api" / "jobs" / "index.html").read_text()
    assert "What defines this run as an experiment" in api  # TrainConfig.identity's docstring, rendered


def _tutorial_files(tmp_path: Path, page: Path = SPEC_TUTORIAL) -> list[tuple[str, str]]:
    """Write the tutorial's titled blocks (its files) into ``tmp_path``; return its other blocks."""
    rest = []
    for language, title, text in blocks(page):
        if title:
            (tmp_path / title).write_text(text)
        else:
            rest.append((language, text))
    return rest


def test_the_spec_tutorial_checks_its_spec_as_written(tmp_path):
    python = [text for language, text in _tutorial_files(tmp_path) if language == "python"]
    assert len(python) == 1
    result = run([sys.executable, "-c", python[0]], tmp_path, 300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "['visit_first', 'end_on_second', 'keep_apart'] safety: ['keep_apart']" in result.stdout
    assert "STL return per agent:" in result.stdout


@pytest.mark.slow
def test_the_spec_tutorial_trains_as_written(tmp_path):
    (command,) = [text.strip() for language, text in _tutorial_files(tmp_path) if language == "bash"]
    args = command.split()
    assert args[:3] == [".venv/bin/python", "-m", "jobs.train"]
    result = run([sys.executable, *args[1:]], tmp_path, 900)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "evaluation (greedy): stl_return" in result.stdout


def test_the_scenario_tutorial_checks_its_scenario_as_written(tmp_path):
    (python,) = [text for language, text in _tutorial_files(tmp_path, SCENARIO_TUTORIAL) if language == "python"]
    result = run([sys.executable, "-c", python], tmp_path, 300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Passed Parallel API test" in result.stdout
    assert "random policy: {'stl_return': " in result.stdout


@pytest.mark.slow
def test_the_scenario_tutorial_trains_as_written(tmp_path):
    """From a folder of its own, as the page says: the env runners import the user's module."""
    (command,) = [text.strip() for language, text in _tutorial_files(tmp_path, SCENARIO_TUTORIAL) if language == "bash"]
    args = command.replace("~/stlmarl", str(ROOT)).split()
    assert args[0] == f"PYTHONPATH={ROOT}"
    assert args[1:4] == [f"{ROOT}/.venv/bin/python", "-m", "jobs.train"]
    result = run([sys.executable, *args[2:]], tmp_path, 900)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "arrival rate" in result.stdout  # the scenario's declared metric, in the progress line
    assert "evaluation (greedy): stl_return" in result.stdout
    assert (tmp_path / "mlflow.db").is_file()


def test_the_readmes_spec_example_loads_and_reads_only_its_scenarios_signals():
    from envs.scenarios import get_scenario
    from stlmarl.stl import load_spec

    (example,) = [text for language, _, text in blocks(ROOT / "README.md") if language == "yaml"]
    spec = load_spec(yaml.safe_load(example))
    given = load_spec(get_scenario("simple_coordination2").spec_path).signals
    assert set(spec.signals) <= set(given)
    assert [f.name for f in spec.safety] == ["keep_apart"]
