"""Bad input at the door of ``python -m jobs.train`` / ``jobs.evaluate`` / ``jobs.reap``, as subprocesses: each
fails before any Ray worker starts, with one ``error:`` line naming the value (and the allowed
ones where there is a list), exit code 2 (argparse's convention)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "envs" / "specs" / "simple_spread2.yaml"
GOOD_FORMULA = "eventually[0, H] (cover_first <= eps_1)"
#: the spec file's line (1-based) that holds GOOD_FORMULA, which the bad copies replace
FORMULA_LINE = next(i for i, line in enumerate(SPEC.read_text().splitlines(), 1) if GOOD_FORMULA in line)
SPREAD = ["--scenario", "simple_spread2", "--spec"]

DOWN = {"MLFLOW_TRACKING_URI": "http://127.0.0.1:9"}  # the discard port: nothing answers
NO_ANSWER = "MLFLOW_TRACKING_URI http://127.0.0.1:9: not a store that answers"

#: (module, arguments, what the error line must say[, the environment]); {tmp} is the test's folder
CORPUS = [
    ("train", ["--scenario", "nope"], "scenario: unknown scenario 'nope'; known: simple_coordination2, simple_spread2"),
    ("train", ["--scenario", "no_such_module:SCENARIO"], "cannot import module 'no_such_module' (No module named"),
    ("train", ["--scenario", "envs.scenarios:ARRIVALS"], "has tuple, not a Scenario, as 'ARRIVALS'; its Scenario"),
    ("train", ["--scenario", "envs.scenarios:NOPE"], "'envs.scenarios' has no 'NOPE'; its Scenario objects: none"),
    ("train", ["--method", "nope"], "method: unknown 'nope'; known: ['maa2c', 'maddpg', 'mappo'"),
    ("train", ["--method", "mappo", "--shield", "off"], "--shield is gone: --method names the method"),
    ("train", ["--method", "mappo-hand-shield"], "or a cell <algorithm>-<reward>-<shield|noshield> with algorithm in"),
    ("train", ["--method", "dqn-stl-shield"], "with algorithm in ['mappo', 'maa2c', 'maddpg'] and reward in"),
    ("train", ["--model", "cnn"], "invalid choice: 'cnn' (choose from 'gru', 'mlp')"),
    ("train", ["--env-steps", "0"], "env_steps: must be > 0, got 0"),
    ("train", ["--env-steps", "many"], "argument --env-steps: invalid int value: 'many'"),
    ("train", ["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    ("train", ["--env-runners", "-1"], "env_runners: must be >= 0, got -1"),
    ("train", ["--envs-per-runner", "0"], "envs_per_runner: must be > 0, got 0"),
    ("train", ["--eval-episodes", "-1"], "eval_episodes: must be >= 0, got -1"),
    ("train", ["--checkpoint-every", "-2"], "checkpoint_every: must be >= 0, got -2"),
    ("train", ["--train-batch-size", "0"], "ppo.train_batch_size: must be > 0, got 0"),
    ("train", ["--lr", "-0.1"], "ppo.lr: must be > 0, got -0.1"),
    ("train", ["--spec", "{tmp}/missing.yaml"], "spec: no file '{tmp}/missing.yaml'"),
    ("train", [*SPREAD, "{tmp}/bad.yaml"], f"file line {FORMULA_LINE}): line 1, column 34: unexpected ')'"),
    (
        "train",
        [*SPREAD, "{tmp}/unknown.yaml"],
        "undeclared signal(s) ['cover_frist']; the spec declares: brake_gap, cover_first",
    ),
    (
        "train",
        ["--scenario", "simple_coordination2", "--spec", "{tmp}/difference.yaml"],
        "pays difference rewards (credit: difference), and agent 'agent_0''s info has no 'stl_counterfactual'",
    ),
    ("train", ["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    ("train", ["--resume", "0123456789abcdef"], "--resume 0123456789abcdef: Run with id=0123456789abcdef not found"),
    ("train", ["--resume", "0123456789abcdef", "--seed", "3"], "drop --seed 3"),
    ("train", ["--resume", ""], '--resume : Invalid value "" for parameter'),  # not a new training
    ("evaluate", ["--run-id", "0123456789abcdef"], "--run-id 0123456789abcdef: Run with id=0123456789abcdef not found"),
    ("evaluate", ["--checkpoint", "{tmp}"], "--checkpoint needs --scenario"),
    ("evaluate", ["--checkpoint", "{tmp}", "--scenario", "traffic_jam"], "is not an algorithm checkpoint"),
    ("evaluate", ["--checkpoint", "{tmp}", "--scenario", "mars"], "--scenario: unknown scenario 'mars'; known:"),
    ("evaluate", [], "one of the arguments --run-id --checkpoint is required"),
    ("train", ["--env-config", "bogus=1"], "env_config: traffic_jam.bogus: unknown key; allowed: accel_limit, action,"),
    ("train", ["--env-config", "n_agents=0"], "env_config: traffic_jam.n_agents: must be > 0, got 0"),
    ("train", ["--env-config", "max_speed=fast"], "env_config: traffic_jam.max_speed: must be float, got 'fast'"),
    ("train", ["--env-config", "n_agents"], "--env-config 'n_agents': expected KEY=VALUE"),
    (
        "train",
        ["--scenario", "simple_spread2", "--env-config", "nope=2"],
        "env_config: simple_spread2.nope: unknown key; allowed: N, local_ratio, max_cycles,",
    ),
    (
        "train",
        ["--scenario", "simple_spread2", "--env-config", "N=0"],
        "env_config: simple_spread2.N: must be > 0, got 0",
    ),
    ("train", ["--env-steps", "256"], f"{NO_ANSWER}: API request", DOWN),
    ("train", [], "MLFLOW_TRACKING_URI nosuch://x: not a store that answers:", {"MLFLOW_TRACKING_URI": "nosuch://x"}),
    ("reap", [], NO_ANSWER, DOWN),
    ("reap", ["--seed", "1"], "unrecognized arguments: --seed 1"),
    ("train", ["--reap"], "unrecognized arguments: --reap"),  # its own job now: jobs.reap
    ("train", ["--resume", "0123456789abcdef"], NO_ANSWER, DOWN),
    ("evaluate", ["--run-id", "0123456789abcdef"], NO_ANSWER, DOWN),
]


def invoke(module: str, args: list[str], tmp: Path, environment: dict | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["MLFLOW_TRACKING_URI"] = f"sqlite:///{tmp / 'mlflow.db'}"
    env.update(environment or {})
    return subprocess.run(
        [sys.executable, "-m", f"jobs.{module}", *(a.format(tmp=tmp) for a in args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.fixture(scope="module")
def answers(tmp_path_factory) -> dict[int, tuple[subprocess.CompletedProcess, Path]]:
    """Every invocation of :data:`CORPUS`, two at a time (most of each is Python importing Ray)."""
    tmp = tmp_path_factory.mktemp("bad_input")
    text = SPEC.read_text()
    assert GOOD_FORMULA in text
    (tmp / "bad.yaml").write_text(text.replace(GOOD_FORMULA, "eventually[0, H] (cover_first <= )"))
    coordination = (ROOT / "envs" / "specs" / "simple_coordination2.yaml").read_text()
    (tmp / "difference.yaml").write_text(coordination + "credit: difference\n")  # its env has no counterfactuals
    (tmp / "unknown.yaml").write_text(text.replace(GOOD_FORMULA, "eventually[0, H] (cover_frist <= eps_1)"))
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda case: invoke(case[0], case[1], tmp, *case[3:]), CORPUS))
    return {i: (result, tmp) for i, result in enumerate(results)}


IDS = [f"{i}-{case[0]}-{' '.join(case[1])}" for i, case in enumerate(CORPUS)]


@pytest.mark.parametrize("index", range(len(CORPUS)), ids=IDS)
def test_bad_input_fails_at_the_door_with_exit_2_and_says_why(answers, index):
    module, _, expected, *_ = CORPUS[index]
    result, tmp = answers[index]
    errors = [line for line in result.stderr.splitlines() if "error:" in line]
    assert result.returncode == 2, result.stderr[-2000:]
    assert len(errors) == 1, result.stderr[-2000:]
    assert expected.format(tmp=tmp) in errors[0]
    assert errors[0].startswith(f"python -m jobs.{module}: error:")
    assert "Started a local Ray instance" not in result.stdout + result.stderr  # before any worker
    assert "Traceback" not in result.stderr


HEAVY = ("ray", "torch", "mlflow", "highway_env", "mpe2", "numba", "pygame", "matplotlib")


def test_the_door_imports_no_heavy_library():
    """``jobs.train`` and ``jobs.evaluate`` check their flags before Ray, torch, MLflow and the
    simulators load (1-7 s each): a typo, ``--help``, a bad value answers in about a second, and
    this corpus runs in a minute instead of four. A top-level import of one of them fails this."""
    probe = f"import sys, jobs.train, jobs.evaluate; print(sorted(set(sys.modules) & {set(HEAVY)!r}))"
    result = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]", result.stdout


def test_resuming_a_finished_run_is_refused_and_trains_nothing(tmp_path):
    """``--resume`` of a FINISHED run: exit 2, "nothing to resume", and the store holds the one
    run as it was (a door that trained it again, in a new run or the same, fails this)."""
    from mlflow import MlflowClient

    from jobs.run_config import TrainConfig

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = client.create_experiment("traffic_jam", artifact_location=str(tmp_path / "artifacts"))
    run_id = client.create_run(experiment, run_name="done").info.run_id
    config = TrainConfig(env_steps=256, env_runners=0, eval_episodes=0, output=str(tmp_path / "runs"))
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(dataclasses.asdict(config)))
    client.log_artifact(run_id, str(tmp_path / "config.yaml"))  # a valid config: a resume could train it
    client.log_metric(run_id, "eval/stl_return", -1.0, step=256)
    client.set_terminated(run_id, status="FINISHED")
    result = invoke("train", ["--resume", run_id], tmp_path)
    errors = [line for line in result.stderr.splitlines() if "error:" in line]
    assert result.returncode == 2, result.stdout[-2000:] + result.stderr[-2000:]
    assert len(errors) == 1, result.stderr[-2000:]
    assert f"--resume {run_id}: run {run_id} is FINISHED: nothing to resume" in errors[0]
    assert "Started a local Ray instance" not in result.stdout + result.stderr
    (run,) = client.search_runs([experiment])
    assert (run.info.run_id, run.info.status) == (run_id, "FINISHED")
    assert [p.step for p in client.get_metric_history(run_id, "eval/stl_return")] == [256]
    assert not (tmp_path / "runs").exists()
