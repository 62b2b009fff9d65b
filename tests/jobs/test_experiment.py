"""Experiment files (jobs.experiment): the shipped ones load, bad ones fail at their key's line."""

from __future__ import annotations

from pathlib import Path

import pytest

from jobs.experiment import ExperimentError, load_experiment, main
from stlmarl.methods import METHODS

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "experiments").glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_experiment_loads(path):
    experiment = load_experiment(path)
    cells = experiment.cells()
    assert len(cells) == (len(experiment.methods) + len(experiment.variants)) * len(experiment.seeds)
    # the paper's methods by name, and the file's named variants
    assert {c.method for c in cells} <= set(METHODS) | {v.name for v in experiment.variants}
    for config in cells:
        config.validate()
        assert config.scenario == experiment.scenario


def test_cells_carry_every_setting(tmp_path):
    spec = tmp_path / "specs" / "mine.yaml"
    spec.parent.mkdir()
    spec.write_text((ROOT / "envs/specs/simple_spread2.yaml").read_text())
    path = tmp_path / "exp.yaml"
    path.write_text(
        "scenario: simple_spread2\nspec: specs/mine.yaml\nmethods: [stl_guided, maa2c-baseline-noshield]\n"
        "seeds: [3, 4]\nenv_steps: 5000\neval_episodes: 0\n"
        "train: {envs_per_runner: 2, env_config: {N: 4}}\nppo: {lr: 0.001, rollout_fragment_length: 25}\n"
    )
    experiment = load_experiment(path)
    assert experiment.name == "exp"
    cells = experiment.cells()
    assert [(c.method, c.seed) for c in cells] == [
        ("stl_guided", 3),
        ("stl_guided", 4),
        ("maa2c-baseline-noshield", 3),
        ("maa2c-baseline-noshield", 4),
    ]
    last = cells[-1]
    assert (last.algorithm, last.reward, last.shield) == ("maa2c", "baseline", False)
    assert (last.env_steps, last.eval_episodes, last.envs_per_runner, last.env_config) == (5000, 0, 2, {"N": 4})
    assert last.ppo == {"lr": 0.001, "rollout_fragment_length": 25}
    assert last.maddpg == {}
    assert Path(last.spec) == spec  # relative to the experiment file
    assert last.env_kwargs["spec"] == last.spec


def test_cells_run_in_one_process_with_jobs_trains_envs_unless_the_file_sets_the_layout(tmp_path):
    from jobs.run_config import TrainConfig
    from jobs.sweep import cells_at_once

    path = tmp_path / "exp.yaml"
    path.write_text(GOOD)
    cell = load_experiment(path).cells()[0]
    default = TrainConfig()
    assert (cell.env_runners, cell.envs_per_runner) == (0, default.env_runners * default.envs_per_runner)
    assert cells_at_once(cell, 2) == 2
    assert cells_at_once(cell, 1) == 1
    for layout, expected in (("{env_runners: 1}", (1, default.envs_per_runner)), ("{envs_per_runner: 4}", (2, 4))):
        path.write_text(GOOD + f"train: {layout}\n")
        cell = load_experiment(path).cells()[0]
        assert (cell.env_runners, cell.envs_per_runner) == expected
    assert cells_at_once(cell, 2) == 1  # two remote runners: one CPU each
    assert cells_at_once(cell, 7) == 3


def test_maddpg_cells_take_the_maddpg_settings_and_ppo_cells_the_ppo_ones(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text(
        "scenario: simple_coordination2\nmethods: [stl_maddpg, stl_guided]\nseeds: [0]\n"
        "ppo: {lr: 0.001}\nmaddpg: {tau: 0.02, train_batch_size: 512}\n"
    )
    maddpg, mappo = load_experiment(path).cells()
    assert (maddpg.algorithm, maddpg.maddpg, maddpg.ppo) == ("maddpg", {"tau": 0.02, "train_batch_size": 512}, {})
    assert (mappo.algorithm, mappo.maddpg, mappo.ppo) == ("mappo", {}, {"lr": 0.001})


def test_the_budget_defaults_to_the_scenarios(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text("scenario: traffic_jam_expansion\nmethods: [mappo]\nseeds: [0]\n")
    (cell,) = load_experiment(path).cells()
    assert cell.env_steps == 600_000


GOOD = "scenario: traffic_jam\nmethods: [stl_guided, mappo]\nseeds: [0, 1]\n"
# (file text, the key the error names, its line)
BAD = {
    "unknown key": (GOOD + "budget: 5\n", "budget", 4, "allowed: name, scenario"),
    "missing seeds": ("scenario: traffic_jam\nmethods: [mappo]\n", "seeds", 1, "missing"),
    "unknown scenario": (
        "scenario: carla\nmethods: [mappo]\nseeds: [0]\n",
        "scenario",
        1,
        "known: simple_coordination2",
    ),
    "unknown method": (
        "scenario: traffic_jam\nmethods:\n  - mappo\n  - mapo\nseeds: [0]\n",
        r"methods\[1\]",
        4,
        "known: \\['maa2c'",
    ),
    "a method twice": (
        "scenario: traffic_jam\nmethods: [stl_guided, mappo-stl-shield]\nseeds: [0]\n",
        r"methods\[1\]",
        2,
        "already listed",
    ),
    "empty methods": ("scenario: traffic_jam\nmethods: []\nseeds: [0]\n", "methods", 2, "must not be empty"),
    "a seed not a number": (
        "scenario: traffic_jam\nmethods: [mappo]\nseeds: [0, one]\n",
        r"seeds\[1\]",
        3,
        "must be int, got 'one'",
    ),
    "a seed twice": ("scenario: traffic_jam\nmethods: [mappo]\nseeds:\n  - 1\n  - 1\n", r"seeds\[1\]", 5, "twice"),
    "no budget": (GOOD + "env_steps: 0\n", "env_steps", 4, "must be > 0, got 0"),
    "a bool budget": (GOOD + "env_steps: true\n", "env_steps", 4, "must be int, got True"),
    "train sets a seed": (GOOD + "train:\n  seed: 3\n", "train.seed", 5, "not a setting here"),
    "train unknown": (GOOD + "train: {runners: 3}\n", "train.runners", 4, "allowed: env_runners"),
    "train wrong type": (GOOD + "train:\n  env_runners: two\n", "train.env_runners", 5, "must be int"),
    "train bad value": (GOOD + "train:\n  env_runners: -1\n", "train.env_runners", 5, ">= 0"),
    "ppo unknown": (GOOD + "ppo:\n  learning_rate: 0.1\n", "ppo.learning_rate", 5, "allowed: train_batch_size"),
    "ppo wrong type": (GOOD + "ppo:\n  lr: fast\n", "ppo.lr", 5, "must be float"),
    "ppo out of bounds": (GOOD + "ppo:\n  gamma: 1.5\n", "ppo.gamma", 5, "must be <= 1, got 1.5"),
    "ppo bool for int": (GOOD + "ppo:\n  num_epochs: yes\n", "ppo.num_epochs", 5, "must be int"),
    "a key twice": (GOOD + "ppo: {lr: 0.1, lr: 0.2}\n", "ppo.lr", 4, "twice"),
    "maddpg unknown": (GOOD + "maddpg:\n  polyak: 0.1\n", "maddpg.polyak", 5, "allowed: actor_lr"),
    "maddpg bad value": (
        "scenario: simple_spread2\nmethods: [stl_guided, maddpg]\nseeds: [0]\nmaddpg:\n  tau: -0.5\n",
        "maddpg.tau",
        5,
        "must be > 0, got -0.5",
    ),
    "no spec file": (GOOD + "spec: nowhere.yaml\n", "spec", 4, "cannot read spec file"),
    "not YAML": (GOOD + "ppo: {lr: [\n", "file", 5, "not valid YAML"),
    "not a mapping": ("- scenario\n", "file", 1, "mapping"),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_a_bad_experiment_names_its_key_and_line(tmp_path, case):
    text, key, line, message = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ExperimentError, match=rf"bad.yaml:{line}:\d+: {key}: .*{message}"):
        load_experiment(path)


def test_a_malformed_formula_in_the_spec_is_located_in_both_files(tmp_path):
    spec = tmp_path / "spec.yaml"
    good = (ROOT / "envs/specs/traffic_jam.yaml").read_text()
    spec.write_text(good.replace("eventually[0, H] (dist_dest <= eps_2)", "eventually[0, H] (dist_dest <=)"))
    path = tmp_path / "exp.yaml"
    path.write_text(GOOD + "spec: spec.yaml\n")
    with pytest.raises(ExperimentError, match=r"exp.yaml:4:7: spec: .*spec.yaml.*line \d+, column \d+"):
        load_experiment(path)


def test_the_cli_lists_the_trainings_and_rejects_a_bad_file(tmp_path, capsys):
    main([str(ROOT / "experiments" / "traffic_jam_quick.yaml")])
    out = capsys.readouterr().out
    budget = load_experiment(ROOT / "experiments" / "traffic_jam_quick.yaml").env_steps
    assert f"8 trainings, {8 * budget:,} env steps in all" in out
    assert "each training samples its envs itself (16 envs)" in out
    assert "mappo_noshield             seed 1" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD["unknown method"][0])
    with pytest.raises(SystemExit) as exit_info:
        main([str(bad)])
    assert exit_info.value.code == 2
    assert "bad.yaml:4:5: methods[1]: unknown 'mapo'" in capsys.readouterr().err


def test_reproduce_runs_the_papers_sweeps(monkeypatch, capsys, tmp_path):
    from jobs import reproduce

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    ran = []
    monkeypatch.setattr(reproduce, "sweep", lambda experiment: ran.append(experiment.name))
    reproduce.main(["--quick"])
    assert ran == ["traffic_jam_quick"]
    assert "no finished training timed in this store yet" in capsys.readouterr().out  # no constants
    ran.clear()
    reproduce.main([])
    assert ran == ["traffic_jam", "traffic_jam_expansion", "simple_coordination2", "simple_spread2"]


def timed_run(client, experiment_id: str, *, scenario: str, method: str, loop_s: float, steps: int, wall_s: float):
    """A finished run as jobs.train logs it: its phases' seconds, its wall time."""
    run = client.create_run(experiment_id, start_time=1_000_000, tags={"scenario": scenario, "method": method})
    client.log_metric(run.info.run_id, "time/loop_s", loop_s, step=steps)
    client.log_metric(run.info.run_id, "time/loop_env_steps", steps, step=steps)
    client.set_terminated(run.info.run_id, "FINISHED", end_time=1_000_000 + int(wall_s * 1000))


def test_the_estimate_comes_from_the_trainings_the_store_timed(tmp_path):
    from mlflow.tracking import MlflowClient

    from jobs import reproduce

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("traffic_jam_quick")
    # stl_guided: 10 s per 1,000 env steps, 30 s besides; the other methods only the scenario's rate
    for loop_s in (100.0, 100.0, 400.0):  # medians, not means: the slow third run does not count
        timed_run(
            client,
            experiment,
            scenario="traffic_jam",
            method="stl_guided",
            loop_s=loop_s,
            steps=10_000,
            wall_s=loop_s + 30,
        )
    timed_run(client, experiment, scenario="traffic_jam", method="mappo", loop_s=50.0, steps=10_000, wall_s=70.0)
    running = client.create_run(experiment, tags={"scenario": "traffic_jam", "method": "mappo"})  # not finished
    client.log_metric(running.info.run_id, "time/loop_s", 1e6)
    client.log_metric(running.info.run_id, "time/loop_env_steps", 1)
    rates = reproduce.logged_rates(uri)
    assert rates[("traffic_jam", "stl_guided")] == reproduce.Rate(10.0, 30.0, 3)
    assert rates[("traffic_jam", "mappo")] == reproduce.Rate(5.0, 20.0, 1)
    assert rates[("traffic_jam", "*")].runs == 4
    hours, unknown = reproduce.expected_hours(("traffic_jam_quick",), rates)
    # the quick file: 4 methods x 2 seeds x its budget, two trainings at a time on the local
    # Ray's 2 CPUs; maa2c and mappo_noshield at the scenario's medians (loop 10 s per 1,000,
    # fixed 30 s)
    k = load_experiment(ROOT / "experiments" / "traffic_jam_quick.yaml").env_steps / 1000
    expected = (2 * (k * 10 + 30) + 2 * (k * 5 + 20) + 4 * (k * 10 + 30)) / 2
    assert hours == pytest.approx(expected / 3600)
    assert reproduce.expected_hours(("traffic_jam_quick",), rates, cpus=1)[0] == pytest.approx(2 * expected / 3600)
    assert unknown == []
    hours, unknown = reproduce.expected_hours(("traffic_jam_quick", "simple_spread2"), rates)
    assert unknown == ["simple_spread2"]
    assert hours == pytest.approx(expected / 3600)
    line = reproduce.estimate_line(("traffic_jam_quick", "simple_spread2"), uri)
    assert f"about {expected / 3600:.1f} h" in line
    assert "not counting simple_spread2" in line
