"""jobs.stock_spread: MADDPG and MAPPO on mpe2's stock Simple Spread, tracked in a real MLflow store."""

from __future__ import annotations

import numpy as np
import pytest
from mlflow import MlflowClient

from jobs import stock_spread
from stlmarl.rllib.evaluation import episode_returns, load_modules, random_policy


def test_both_algorithms_train_evaluate_and_are_compared(ray_session, tmp_path, monkeypatch, capsys):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    flags = ["--env-runners", "0", "--envs-per-runner", "2", "--output", str(tmp_path / "runs")]
    stock_spread.main(["--env-steps", "300", "--eval-episodes", "2", *flags])
    client = MlflowClient(uri)
    (experiment,) = [e for e in client.search_experiments() if e.name == stock_spread.EXPERIMENT]
    runs = {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}
    assert set(runs) == {"maddpg__0", "mappo__0", "comparison"}
    for name in ("maddpg__0", "mappo__0"):
        run = runs[name]
        assert run.info.status == "FINISHED"
        assert {"train/return", "eval/return", "eval_stochastic/return"} <= set(run.data.metrics)
        # the greedy return of the saved policy on the held-out episodes, as the job logged it
        modules = load_modules(tmp_path / "runs" / stock_spread.EXPERIMENT / name)
        greedy = episode_returns(modules, stock_spread.make_stock_spread, episodes=2)
        assert run.data.metrics["eval/return"] == pytest.approx(greedy.mean())
    assert [a.path for a in client.list_artifacts(runs["comparison"].info.run_id)] == ["curves.png"]
    assert "random policy: eval/return" in capsys.readouterr().out


def test_episode_returns_sum_the_envs_own_reward_over_agents_and_steps():
    one = episode_returns(random_policy(5, seed=3), stock_spread.make_stock_spread, episodes=1)
    env = stock_spread.make_stock_spread()
    act = random_policy(5, seed=3)
    env.reset(seed=2**31)
    total = 0.0
    while env.agents:
        _, rewards, *_ = env.step(act({a: {} for a in env.agents}))
        total += sum(rewards.values())
    assert one.shape == (1,)
    assert one[0] == pytest.approx(total)
    assert np.isfinite(one).all()
