"""The repository's own contracts: quick start, CI, layering, lint."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow import MlflowClient

from jobs.experiment import load_experiment

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ["stlmarl", "envs", "callbacks", "jobs"]  # each may import only those before it
RLLIB_HOMES = ("stlmarl/rllib", "callbacks")


def quick_start_commands() -> list[str]:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "the quick start has a bash block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_quick_start_is_exactly_two_commands():
    commands = quick_start_commands()
    assert len(commands) == 2
    assert commands[0].endswith(" -m jobs.reproduce --quick")  # the main job: the quick reproduction
    assert commands[1].endswith("-m pytest")


def test_the_readme_is_a_manual_of_at_most_300_lines():
    """Measurements' history, per-version tables and what did not work live in docs/."""
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert quick_start_commands()[1] in ci
    assert "set -euo pipefail" in ci
    # the slow suite after it, less only the main command run whole (marker quickstart)
    assert '.venv/bin/python -m pytest -m "slow and not quickstart" -n 0' in ci


def test_platform_is_not_a_package_and_shadows_nothing():
    assert (ROOT / "platform").is_dir()
    assert not (ROOT / "platform" / "__init__.py").exists()
    probe = "import platform, uuid; assert hasattr(platform, 'python_version'); uuid.uuid4()"
    subprocess.run([sys.executable, "-c", probe], cwd=ROOT, check=True)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _modules(top: str):
    return sorted((ROOT / top).rglob("*.py"))


@pytest.mark.parametrize("layer", LAYERS)
def test_layering(layer):
    forbidden = LAYERS[LAYERS.index(layer) + 1 :]
    for path in _modules(layer):
        for name in _imports(path):
            assert name.split(".")[0] not in forbidden, f"{path.relative_to(ROOT)} imports {name}"


def test_rllib_is_imported_only_in_its_homes():
    for top in LAYERS:
        for path in _modules(top):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith(RLLIB_HOMES):
                continue
            for name in _imports(path):
                assert not name.startswith("ray.rllib"), f"{rel} imports {name}"
    for path in _modules("stlmarl/stl"):
        assert not any(n.split(".")[0] == "ray" for n in _imports(path)), path


def test_ruff_lint_and_format_are_clean():
    ruff = Path(sys.executable).with_name("ruff")
    for args in (["check", "."], ["format", "--check", "."]):
        result = subprocess.run([str(ruff), *args], cwd=ROOT, capture_output=True, text=True, check=False)
        assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.slow
@pytest.mark.quickstart  # 14-16 minutes on 2 cores: .ci/run leaves it out (see there)
def test_the_quick_start_main_job_reproduces_the_quick_table(tmp_path):
    """The README's first command, after its install steps, in a fresh directory: the quick
    sweep's eight trainings under one parent run, its report, the dashboard addresses."""
    command = quick_start_commands()[0].split("&&")[-1].split()
    assert command[:3] == [".venv/bin/python", "-m", "jobs.reproduce"]
    env = {k: v for k, v in os.environ.items() if k not in {"RAY_ADDRESS", "MLFLOW_TRACKING_URI"}}
    result = subprocess.run(
        [sys.executable, *command[1:]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800, check=False
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("traffic_jam").experiment_id])
    (parent,) = [r for r in runs if r.data.tags.get("role") == "sweep"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert parent.info.status == "FINISHED"
    assert len(children) == 8
    assert {r.data.tags["method"] for r in children} == {"stl_guided", "mappo", "maa2c", "mappo_noshield"}
    assert all(r.info.status == "FINISHED" and "eval/safety_rate" in r.data.metrics for r in children)
    # the STL-guided method has learned at the quick budget: most of its agents arrive, each seed
    assert all(r.data.metrics["eval/arrival_rate"] >= 0.5 for r in children if r.data.tags["method"] == "stl_guided")
    table = (tmp_path / "reports" / "traffic_jam_quick" / "table.md").read_text()
    budget = load_experiment(ROOT / "experiments" / "traffic_jam_quick.yaml").env_steps
    assert table.count(f"| {budget:,} | 0, 1 |") == 4, table  # a row per method, both seeds
    assert "dashboard: http://127.0.0.1:5000/#/experiments/" in result.stdout
    assert "compare:   http://127.0.0.1:5000/#/compare-runs?" in result.stdout
    print(table)  # the table of this run, for the record (pytest -s)


@pytest.mark.slow
def test_the_single_training_of_the_quick_start_text_runs(tmp_path):
    """``jobs.train --env-steps 4096``, which the quick start names as the one-minute training."""
    assert "`python -m jobs.train --env-steps 4096`" in (ROOT / "README.md").read_text()
    env = {k: v for k, v in os.environ.items() if k not in {"RAY_ADDRESS", "MLFLOW_TRACKING_URI"}}
    result = subprocess.run(
        [sys.executable, "-m", "jobs.train", "--env-steps", "4096"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "evaluation (greedy): stl_return" in result.stdout
    assert "evaluation (sampled): stl_return" in result.stdout
    run_id = re.search(r"MLflow run (\w+)", result.stdout).group(1)
    run = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(run_id)
    assert run.info.status == "FINISHED"
    assert "eval/stl_return" in run.data.metrics
    assert "eval_stochastic/arrival_rate" in run.data.metrics
    assert "mlflow ui --backend-store-uri" in result.stdout


def test_the_stl_demo_runs():
    result = subprocess.run(
        [sys.executable, "-m", "jobs.stl_demo", "--every", "50"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "STL return over" in result.stdout
    returns = [float(v) for v in re.findall(r"agent_\d (-?\d+\.\d)", result.stdout.split("STL return over")[1])[:3]]
    assert returns[0] > returns[1] > returns[2]  # straight through > wait and merge > crash
    assert "line 1, column" in result.stdout


def demo_returns(spec: Path) -> list[float]:
    result = subprocess.run(
        [sys.executable, "-m", "jobs.stl_demo", "--every", "50", "--spec", str(spec)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    tail = result.stdout.split("STL return over")[1]
    return [float(v) for v in re.findall(r"agent_\d (-?\d+\.\d)", tail)[:3]]


def test_the_stl_demo_pays_a_formula_at_end_or_as_progress_the_same_total(tmp_path):
    data = yaml.safe_load((ROOT / "envs/specs/traffic_jam.yaml").read_text())
    goal = next(f for f in data["formulas"] if f["name"] == "reach_destination")
    goal["weight"] = 1.0
    returns = {}
    for paid in ("every_step", "at_end", "progress"):
        goal["paid"] = paid
        (tmp_path / f"{paid}.yaml").write_text(yaml.safe_dump(data))
        returns[paid] = demo_returns(tmp_path / f"{paid}.yaml")
    assert returns["progress"] == pytest.approx(returns["at_end"], abs=0.11)  # printed to 0.1
    assert returns["every_step"] != pytest.approx(returns["at_end"], abs=1.0)  # a distance paid 100 times
