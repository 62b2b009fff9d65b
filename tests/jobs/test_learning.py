"""Slow: STL-guided MAPPO learns. Budget: 40,960 env steps (40 iterations of 1,024) on 2 env
runners x 8 envs (the defaults), about 2-3 minutes on 2 cores.

The STL return of one Traffic-jam episode varies by thousands between start configurations
(clipped robustness terms saturate over 150 steps x 3 agents), so the comparison uses many
episodes: the training policy's STL return over its last 5 iterations (the policy as it samples,
~50 episodes) against a uniformly random policy over the shield's allowed actions over 40
episodes. Greedy evaluation is reported, not asserted (see the issue note)."""

from __future__ import annotations

import numpy as np
import pytest
from mlflow import MlflowClient

from envs.scenarios import get_scenario
from jobs.train import TrainConfig, train
from stlmarl.rllib.evaluation import evaluate, random_policy
from stlmarl.stl import load_spec

BUDGET = 40_960
EPISODES = 10
RANDOM_EPISODES = 40


@pytest.mark.slow
def test_stl_guided_mappo_beats_random_with_zero_collisions(ray_session, tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    config = TrainConfig(env_steps=BUDGET, eval_episodes=EPISODES, checkpoint_every=0, output=str(tmp_path / "runs"))
    run_id = train(config)
    client = MlflowClient(uri)
    trained = client.get_run(run_id).data.metrics

    scenario = get_scenario("traffic_jam")
    spec = load_spec(scenario.spec_path)
    baseline = evaluate(
        random_policy(8, seed=0), scenario.make_env, spec, shield_spec=spec, episodes=RANDOM_EPISODES, seed_base=0
    )
    random_return = baseline.metrics()["stl_return"]
    curve = [m.value for m in sorted(client.get_metric_history(run_id, "train/stl_return"), key=lambda m: m.step)]
    learned = float(np.mean(curve[-5:]))
    greedy = trained["eval/stl_return"]
    print(f"STL return: training policy {learned:.1f} (greedy eval {greedy:.1f}), random {random_return:.1f}")
    assert learned > random_return
    assert baseline.metrics()["collisions"] == 0

    assert trained["eval/collisions"] == 0
    for key in ("train/collisions", "train/safety_rate"):
        history = [m.value for m in client.get_metric_history(run_id, key)]
        assert history
        assert np.all(np.asarray(history) == (0.0 if key == "train/collisions" else 1.0)), key
