"""jobs.train and jobs.evaluate in this process, on the shared local Ray and a real MLflow store."""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import ray
import torch
from mlflow import MlflowClient

import jobs.train as train_job
from envs.scenarios import get_scenario
from jobs import evaluate as evaluate_job
from jobs.resume import resumable
from jobs.run_config import TrainConfig, checked, spec_digest
from jobs.train import parse_args, train
from stlmarl.checks import InputError
from stlmarl.tracking.provenance import provenance_tags


def method_args(name: str) -> dict:
    """The TrainConfig factors of a method name, as jobs.train --method sets them."""
    config = parse_args(["--method", name])
    return {"algorithm": config.algorithm, "reward": config.reward, "shield": config.shield}


def tiny(tmp_path, factors: dict | None = None, **overrides) -> TrainConfig:
    base = {
        "env_steps": 256,
        "env_runners": 1,
        "envs_per_runner": 1,
        "eval_episodes": 1,
        "checkpoint_every": 1,
        "output": str(tmp_path / "runs"),
        "ppo": {"train_batch_size": 256, "minibatch_size": 128, "num_epochs": 1},
    }
    return TrainConfig(**{**base, **(factors or {}), **overrides})


@pytest.fixture
def store(tmp_path, monkeypatch) -> str:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def test_flags_become_the_config():
    config = parse_args(["--method", "mappo_noshield", "--seed", "4", "--env-steps", "5000"])
    assert (config.reward, config.shield, config.seed, config.env_steps) == ("baseline", False, 4, 5000)
    assert config.method == "mappo_noshield"


def test_bad_flags_name_the_key(capsys):
    with pytest.raises(SystemExit):
        parse_args(["--env-steps", "0"])
    assert "env_steps" in capsys.readouterr().err
    with pytest.raises(ValueError, match="scenario"):
        TrainConfig(scenario="carla").validate()
    with pytest.raises(InputError, match=r"sampler: must be one of 'batched' or 'rllib', got 'fast'"):
        checked(sampler="fast")
    with pytest.raises(ValueError, match="sampler"):  # a TrainConfig is checked whoever makes it
        TrainConfig(sampler="fast")


def test_the_sampler_used_is_rllibs_where_the_batched_one_cannot_run():
    assert parse_args([]).sampler_used == "batched"
    assert parse_args(["--sampler", "rllib"]).sampler_used == "rllib"
    assert parse_args(["--model", "gru"]).sampler_used == "rllib"
    # the module the run builds decides: ppo["model"] overrides the named model's keys
    assert TrainConfig(model="gru", ppo={"model": {"recurrent": None}}).sampler_used == "batched"
    assert TrainConfig(ppo={"model": {"recurrent": "gru", "max_seq_len": 20}}).sampler_used == "rllib"
    maddpg = ["--method", "stl_maddpg", "--scenario", "simple_spread2"]
    assert parse_args(maddpg).sampler_used == "batched"
    assert parse_args([*maddpg, "--sampler", "rllib"]).sampler_used == "rllib"


def test_training_is_tracked_end_to_end(ray_session, store, tmp_path, monkeypatch, capsys):
    run_id = train(tiny(tmp_path))
    client = MlflowClient(store)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == "traffic_jam"
    tags = run.data.tags
    assert (tags["method"], tags["algorithm"], tags["reward"], tags["shield"], tags["seed"]) == (
        "stl_guided",
        "mappo",
        "stl",
        "on",
        "0",
    )
    for key in (
        "train/stl_return",
        "train/stl_return/agent_2",
        "train/safety_rate",
        "train/arrival_rate",
        "train/shield/fallback_share",
        "eval/stl_return",
        "eval/stl_return_horizon",  # on which a crash never pays (stlmarl.metrics)
        "eval/stl_return_horizon/agent_2",
        "eval/satisfaction/safe_distance",  # over each agent's whole episode
        "eval/task_satisfaction",
        "eval/safety_satisfaction",
        "eval/step_satisfaction/safe_distance",
        "eval/arrival_rate",
        "eval_stochastic/stl_return",
        "eval_stochastic/stl_return_horizon",
        "train/step_satisfaction/safe_distance",
        "time/build_s",  # the phases, for jobs.reproduce's estimate
        "time/loop_s",
        "time/evaluation_s",
        "time/artifacts_s",
    ):
        assert key in run.data.metrics, key
    assert run.data.metrics["time/loop_env_steps"] == 256
    (point,) = client.get_metric_history(run_id, "train/stl_return")
    assert point.step == 256  # step = env steps sampled
    assert run.data.params["env_steps"] == "256"
    assert run.data.params["ppo.train_batch_size"] == "256"
    assert run.data.params["sampler"] == "batched"  # the built-in scenarios' default
    assert {a.path for a in client.list_artifacts(run_id, "eval")} == {"eval/episode.gif", "eval/robustness.png"}
    assert "learning_curves.png" in {a.path for a in client.list_artifacts(run_id)}
    assert (tmp_path / "runs" / run.info.run_name / "checkpoint_00001").is_dir()  # every K iterations
    # what regenerates it: the commit, the packages, the spec's text
    assert tags["mlflow.source.git.commit"] == provenance_tags()["mlflow.source.git.commit"]
    assert tags["version.ray"] == ray.__version__
    assert tags["version.torch"] == torch.__version__
    assert tags["git.dirty"] in {"true", "false"}
    assert [a.path for a in client.list_artifacts(run_id, "spec")] == ["spec/traffic_jam.yaml"]
    assert tags["spec_digest"] == spec_digest(get_scenario("traffic_jam").spec_path)  # the terms it was scored on

    evaluate_job.main(["--run-id", run_id, "--episodes", "1"])  # evaluation of a finished run, by id
    assert len(client.get_metric_history(run_id, "eval/stl_return")) == 2
    assert len(client.get_metric_history(run_id, "eval_stochastic/stl_return")) == 2

    # a checkpoint copied elsewhere is loaded (it is a pickle) only when trusted
    monkeypatch.chdir(tmp_path)
    copied = shutil.copytree(tmp_path / "runs" / run.info.run_name / "checkpoint_00001", tmp_path / "copied")
    args = ["--checkpoint", str(copied), "--scenario", "traffic_jam", "--episodes", "1"]
    with pytest.raises(SystemExit):
        evaluate_job.main(args)
    capsys.readouterr()
    evaluate_job.main([*args, "--trust-checkpoint"])
    assert "evaluation (greedy): stl_return" in capsys.readouterr().out


def test_maa2c_trains_and_is_tagged(ray_session, store, tmp_path):
    assert parse_args(["--method", "maa2c-stl-shield"]).method == "maa2c-stl-shield"
    with pytest.raises(InputError, match=r"algorithm: must be one of 'mappo', 'maa2c' or 'maddpg', got 'a3c'"):
        checked(algorithm="a3c")
    run_id = train(tiny(tmp_path, method_args("maa2c"), eval_episodes=0, checkpoint_every=0))
    run = MlflowClient(store).get_run(run_id)
    assert run.info.status == "FINISHED"
    tags = run.data.tags
    assert (tags["method"], tags["algorithm"], tags["reward"], tags["shield"]) == ("maa2c", "maa2c", "baseline", "on")
    assert "train/arrival_rate" in run.data.metrics


def test_maddpg_trains_on_an_mpe_task_and_its_checkpoint_evaluates(ray_session, store, tmp_path):
    maddpg = {"learning_starts": 200, "train_batch_size": 64, "env_steps_per_update": 50, "buffer_capacity": 5000}
    config = tiny(
        tmp_path,
        method_args("stl_maddpg"),
        scenario="simple_coordination2",
        env_steps=500,
        checkpoint_every=0,
        ppo={},
        maddpg=maddpg,
    )
    run_id = train(config)
    run = MlflowClient(store).get_run(run_id)
    assert run.info.status == "FINISHED"
    tags, params, metrics = run.data.tags, run.data.params, run.data.metrics
    assert (tags["method"], tags["algorithm"], tags["reward"], tags["shield"]) == ("stl_maddpg", "maddpg", "stl", "on")
    assert (params["maddpg.tau"], params["maddpg.train_batch_size"]) == ("0.01", "64")
    for key in ("critic_loss", "actor_loss", "q_mean"):
        assert f"learner/shared/{key}" in metrics, key
    assert metrics["train/collisions"] == 0
    # the evaluation loaded the MADDPG module from the checkpoint and ran it under the shield
    assert "eval/covered_second" in metrics
    assert "eval_stochastic/stl_return" in metrics


def test_a_gru_policy_trains_evaluates_and_is_tagged(ray_session, store, tmp_path, capsys):
    assert parse_args(["--model", "gru"]).model == "gru"
    with pytest.raises(SystemExit):
        parse_args(["--model", "lstm"])
    assert "--model" in capsys.readouterr().err
    with pytest.raises(InputError, match=r"model: must be one of 'mlp' or 'gru', got 'lstm'"):
        checked(model="lstm")
    run_id = train(tiny(tmp_path, model="gru", checkpoint_every=0))
    run = MlflowClient(store).get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.tags["model"] == "gru"
    assert run.data.params["ppo.model.recurrent"] == "gru"
    assert run.data.params["sampler"] == "rllib"  # the batched sampler runs stateless modules
    # the evaluation restored the recurrent module from the checkpoint and stepped it
    assert "eval/stl_return" in run.data.metrics
    assert "eval_stochastic/stl_return" in run.data.metrics


def test_a_crash_during_training_ends_the_run_failed(ray_session, store, tmp_path, monkeypatch):
    def broken_loop(*args, **kwargs):
        raise RuntimeError("env runner lost")

    monkeypatch.setattr(train_job, "_train_loop", broken_loop)
    with pytest.raises(RuntimeError, match="env runner lost"):
        train(tiny(tmp_path))
    client = MlflowClient(store)
    (experiment,) = [e for e in client.search_experiments() if e.name == "traffic_jam"]
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FAILED"


def test_an_mpe_scenario_trains_with_the_shield_and_logs_its_stages(ray_session, store, tmp_path):
    scenario = "simple_coordination2"
    run_id = train(tiny(tmp_path, scenario=scenario, checkpoint_every=0, env_config={"N": 3}))
    client = MlflowClient(store)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == scenario
    metrics = run.data.metrics
    for key in ("train/visited_first", "train/covered_second", "train/collisions", "train/stl_return"):
        assert key in metrics, key
    assert metrics["train/collisions"] == 0  # the shield
    assert metrics["train/safety_rate"] == 1.0
    for key in ("eval/covered_second", "eval/visited_first", "eval_stochastic/covered_second"):
        assert key in metrics, key
    assert {a.path for a in client.list_artifacts(run_id, "eval")} == {"eval/episode.gif", "eval/robustness.png"}


def test_the_other_mpe_scenario_trains_another_cell_of_the_factor_table(ray_session, store, tmp_path):
    method = "maa2c-baseline-noshield"  # every factor the other test does not take
    run_id = train(tiny(tmp_path, method_args(method), scenario="simple_spread2", eval_episodes=0, checkpoint_every=0))
    run = MlflowClient(store).get_run(run_id)
    assert run.info.status == "FINISHED"
    assert (run.data.tags["method"], run.data.tags["shield"]) == (method, "off")
    assert "train/covered_second" in run.data.metrics


def constant_reward_spec(path, reward_per_step: float):
    """A user's spec for the MPE tasks: one task formula whose robustness is the constant ``K``,
    so each agent's STL reward is ``K`` at every step. The scenario's constants (eps_1, eps_2,
    D_safe) as the env reads them."""
    path.write_text(
        "name: constant\nwindow: 25\n"
        f"constants: {{K: {reward_per_step}, eps_1: 0.1, eps_2: 0.1, D_safe: 0.3}}\n"
        "formulas:\n"
        "  - {name: flat, role: task, weight: 1.0, formula: 'always[0, 24] (0 * visited_first >= -K)'}\n"
    )
    return path


def test_a_users_spec_file_is_the_reward_trained_on(ray_session, store, tmp_path):
    reward_per_step = 2.5  # a formula of the user's (the default spec's reward is never a constant)
    spec = constant_reward_spec(tmp_path / "mine.yaml", reward_per_step)
    config = parse_args(["--scenario", "simple_coordination2", "--method", "mappo-stl-noshield", "--spec", str(spec)])
    assert config.spec_file == spec
    overrides = {"scenario": config.scenario, "spec": config.spec, "eval_episodes": 1, "checkpoint_every": 0}
    run_id = train(tiny(tmp_path, method_args("mappo-stl-noshield"), **overrides))
    client = MlflowClient(store)
    run = client.get_run(run_id)
    episode_return = 3 * 25 * reward_per_step  # 3 agents x 25 rewarded steps (the reset is not rewarded)
    assert run.data.metrics["train/stl_return"] == pytest.approx(episode_return)
    assert run.data.metrics["eval/stl_return"] == pytest.approx(episode_return)  # evaluation scores with it too
    assert run.data.params["spec_file"] == str(spec)
    (logged,) = client.list_artifacts(run_id, "spec")
    assert logged.path == "spec/mine.yaml"
    # evaluating the run later uses the spec logged with it, not the (now deleted) file
    spec.unlink()
    evaluate_job.main(["--run-id", run_id, "--episodes", "1"])
    history = client.get_metric_history(run_id, "eval/stl_return")
    assert [m.value for m in history] == pytest.approx([episode_return] * 2)


def test_a_users_spec_sets_the_mpe_constants_and_the_shield(tmp_path):
    from envs.mpe import simple_coordination2

    text = (train_job.get_scenario("simple_coordination2").spec_path).read_text()
    wide = tmp_path / "wide.yaml"
    wide.write_text(text.replace("eps_1: 0.1 ", "eps_1: 0.5 ").replace("D_safe: 0.3 ", "D_safe: 0.45 "))
    env = simple_coordination2.parallel_env(spec=wide, shield=True)
    assert env.unwrapped.scenario.eps_first == 0.5
    assert env.shield.spec.constants["D_safe"] == 0.45


def test_a_bad_spec_fails_located_before_any_worker_starts(store, tmp_path, monkeypatch):
    def no_ray():
        raise AssertionError("Ray started for a bad spec")

    monkeypatch.setattr(train_job, "init_ray", no_ray)
    good = (train_job.get_scenario("simple_coordination2").spec_path).read_text()
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text(good.replace("eventually[0, H] (dist_first <= eps_1)", "eventually[0, H] (dist_first <=)"))
    with pytest.raises(train_job.STLError, match=r"line \d+, column \d+"):
        train(tiny(tmp_path, scenario="simple_coordination2", spec=str(malformed)))
    undeclared = tmp_path / "undeclared.yaml"
    undeclared.write_text(good.replace("(dist_first <= eps_1)", "(dist_frist <= eps_1)"))
    with pytest.raises(
        train_job.STLError,
        match=r"undeclared.yaml:\d+:\d+: formulas\[0\]\.formula: 'visit_first' reads undeclared .*'dist_frist'",
    ):
        train(tiny(tmp_path, scenario="simple_coordination2", spec=str(undeclared)))
    unknown = tmp_path / "unknown.yaml"  # declared, but not a signal of this env
    unknown.write_text(good.replace("dist_first", "dist_frist"))
    with pytest.raises(train_job.STLError, match=r"unknown.yaml: .*lack 'dist_frist'.*given: .*dist_first"):
        train(tiny(tmp_path, scenario="simple_coordination2", spec=str(unknown)))
    no_constant = tmp_path / "no_constant.yaml"
    no_constant.write_text(good.replace("  D_safe: 0.3 ", "  D_far: 0.3 ").replace(">= D_safe", ">= D_far"))
    with pytest.raises(train_job.STLError, match=r"reads the constant\(s\) D_safe"):
        train(tiny(tmp_path, scenario="simple_coordination2", spec=str(no_constant)))
    assert not (tmp_path / "mlflow.db").exists()  # nor was the MLflow store touched


def test_a_crashed_run_resumes_from_its_checkpoint_in_the_same_run(ray_session, store, tmp_path, monkeypatch, capsys):
    """Iteration 1 checkpointed, iteration 2 logged, then a crash before its checkpoint: the
    resumed training restores checkpoint 1, redoes iteration 2 without logging it again and
    finishes in the same MLflow run, each env step logged once."""
    progress = train_job._progress
    calls = []

    def crash_in_iteration_2(iteration, *args, **kwargs):
        calls.append(iteration)
        if len(calls) == 2:
            raise RuntimeError("driver lost")
        return progress(iteration, *args, **kwargs)

    config = tiny(tmp_path, scenario="simple_coordination2", env_steps=768, eval_episodes=1, checkpoint_every=1)
    monkeypatch.setattr(train_job, "_progress", crash_in_iteration_2)
    with pytest.raises(RuntimeError, match="driver lost"):
        train(config)
    monkeypatch.setattr(train_job, "_progress", progress)
    client = MlflowClient(store)
    (experiment,) = [e for e in client.search_experiments() if e.name == "simple_coordination2"]
    (crashed,) = client.search_runs([experiment.experiment_id])
    assert crashed.info.status == "FAILED"
    assert [p.step for p in client.get_metric_history(crashed.info.run_id, "time/env_steps_per_s")] == [256, 512]
    capsys.readouterr()

    resumed_config, resume = resumable(crashed.info.run_id, client)
    assert dataclasses.replace(resumed_config, ppo={}) == dataclasses.replace(config, ppo={})
    assert resumed_config.ppo.items() >= config.ppo.items()  # the resolved settings: every field
    assert (resume.iteration, resume.checkpoint_steps, resume.logged_steps) == (1, 256, 512)
    train_job.main(["--resume", crashed.info.run_id])
    out = capsys.readouterr().out
    assert "checkpoint_00001 (logged up to 512 env steps)" in out
    iterations = [int(line.split()[1]) for line in out.splitlines() if line.startswith("iter ")]
    assert iterations == [2, 3]  # from the checkpoint on
    (run,) = client.search_runs([experiment.experiment_id])  # no second run
    assert run.info.run_id == crashed.info.run_id
    assert run.info.status == "FINISHED"
    history = client.get_metric_history(run.info.run_id, "time/env_steps_per_s")
    assert sorted(p.step for p in history) == [256, 512, 768]  # each once
    assert "eval/covered_second" in run.data.metrics
    with pytest.raises(ValueError, match="FINISHED: nothing to resume"):
        resumable(run.info.run_id, client)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        train_job.main(["--resume", run.info.run_id, "--seed", "3"])
    assert exit_.value.code == 2
    assert "drop --seed 3" in capsys.readouterr().err
