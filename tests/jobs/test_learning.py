"""Slow: STL-guided MAPPO learns to pass the narrow road (the paper's behavioural claim), and
MAA2C learns it past a random policy.

``jobs.train`` with its defaults (Traffic-jam, STL reward, shield on, 300,000 env steps on 2 env
runners x 8 envs, seed 0), then its own evaluation on 20 held-out episodes, greedy and sampled:
nobody collides, and most agents arrive. About 10 minutes on 2 cores at 500 env steps/s
(machines here vary up to 5x).

The issue's target is >= 80% of agents arriving under the greedy policy. Measured here, seeds 0,
1, 2: greedy 82%, 85%, 97%, see docs/results.md, "Results to expect"; sampled 93%, 98%, 100%.
Training on two env runners is not bit-reproducible (two runs of seed 0 differ from the third
iteration on), and the arrival rate jumps from 0 to ~85% at a discovery point that varies by
seed (50% arriving after 177,000 / 158,000 / 180,000 env steps on seeds 0 / 1 / 2), so the
bars below leave a margin: a run that learns at all clears them, one that does not (0% before
the jump) fails them. The greedy bar is below the target on purpose.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mlflow import MlflowClient

from envs.scenarios import get_scenario
from jobs.run_config import TrainConfig
from jobs.train import parse_args, train
from stlmarl.rllib.evaluation import ModulePolicy, evaluate, load_modules, random_policy
from stlmarl.stl import load_spec

GREEDY_BAR, SAMPLED_BAR = 0.7, 0.8  # arrivals / agents (the target, greedy, is 0.8: see the docstring)


@pytest.mark.slow
def test_stl_guided_mappo_passes_the_narrow_road(ray_session, tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    config = TrainConfig(checkpoint_every=0, output=str(tmp_path / "runs"))  # the defaults: the claim
    assert config.env_steps is None  # the scenario's budget
    assert get_scenario(config.scenario).env_steps <= 300_000
    assert config.eval_episodes == 20
    run_id = train(config)
    client = MlflowClient(uri)
    metrics = client.get_run(run_id).data.metrics
    print(
        f"greedy: arrival rate {metrics['eval/arrival_rate']:.2f}, collisions {metrics['eval/collisions']:.2f}; "
        f"sampled: arrival rate {metrics['eval_stochastic/arrival_rate']:.2f}, "
        f"collisions {metrics['eval_stochastic/collisions']:.2f}"
    )
    assert metrics["eval/arrival_rate"] >= GREEDY_BAR
    assert metrics["eval_stochastic/arrival_rate"] >= SAMPLED_BAR
    assert metrics["eval/collisions"] == 0
    assert metrics["eval_stochastic/collisions"] == 0
    for key in ("train/collisions", "train/safety_rate"):
        history = [m.value for m in client.get_metric_history(run_id, key)]
        assert history
        assert np.all(np.asarray(history) == (0.0 if key == "train/collisions" else 1.0)), key


MAA2C_STEPS = 120_000  # MAA2C (hand reward, shield) on Traffic-jam: see the test's docstring
MAA2C_GREEDY_BAR = 0.5


def untrained_like(modules) -> dict:
    """Freshly initialized modules of the same classes, spaces and model configs."""
    torch.manual_seed(0)
    return {
        mid: type(m)(observation_space=m.observation_space, action_space=m.action_space, model_config=m.model_config)
        for mid, m in modules.items()
    }


@pytest.mark.slow
def test_maa2c_passes_the_narrow_road_past_a_random_policy(ray_session, tmp_path, monkeypatch):
    """``jobs.train --method maa2c --env-steps MAA2C_STEPS`` (seed 0), evaluated greedily on the
    20 held-out episodes, against two floors on the same episodes: the random policy under the
    shield (0% of agents through) and the untrained module's greedy policy (its near-uniform
    logits' argmax drives on: 0-18% through, by initialization). About 7 minutes on 2 cores.

    Measured here, greedy, arriving: seed 0 at 60k / 80k / 100k / 120k / 150k env steps 50% /
    48% / 73% / 90% / 90% (another run of seed 0: 98% at 60k); seeds 1 and 2 at 60k 78% and 42%.
    MAA2C's one gradient step per 1,024-step batch leaves the sampled policy near uniform for long
    (8% arriving sampled at 60k) while its mode already drives through; the bar asks for learning
    past both floors, not for the target."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    config = parse_args(["--method", "maa2c", "--env-steps", str(MAA2C_STEPS), "--checkpoint-every", "0"])
    config.output = str(tmp_path / "runs")
    run_id = train(config)
    run = MlflowClient(uri).get_run(run_id)
    metrics = run.data.metrics
    scenario = get_scenario("traffic_jam")
    spec = load_spec(scenario.spec_path)
    trained = load_modules(tmp_path / "runs" / run.info.run_name / "checkpoint_final")
    floors = {
        name: evaluate(policy, scenario.make_env, spec, shield_spec=spec, episodes=20, record_episode=None).metrics()
        for name, policy in (("random", random_policy(8)), ("untrained", ModulePolicy(untrained_like(trained))))
    }
    floor = max(f["arrival_rate"] for f in floors.values())
    print(
        f"MAA2C greedy: arrival rate {metrics['eval/arrival_rate']:.2f}, collisions {metrics['eval/collisions']:.2f}; "
        + ", ".join(f"{name}: {f['arrival_rate']:.2f}" for name, f in floors.items())
    )
    assert metrics["eval/arrival_rate"] >= MAA2C_GREEDY_BAR
    assert metrics["eval/arrival_rate"] >= floor + 0.25
    assert metrics["eval/collisions"] == 0
