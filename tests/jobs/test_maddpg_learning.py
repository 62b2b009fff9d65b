"""Slow: MADDPG learns mpe2's stock Simple Spread (N = 3, 25 steps, its own reward) past a random
policy, with the paper's hyper-parameters (``MADDPGSettings``), seed 0.

150,000 env steps on 2 env runners x 8 envs (updates from 25,600 on, one per 100 env steps),
then a greedy evaluation on 50 held-out episodes (``EVAL_SEED_BASE + k``). About a minute on a
fast day, five on a slow one. Measured here (2026-12-24), greedy at 150,000 env steps: -53.8 /
-53.8 / -53.1 on seeds 0 / 1 / 2 against the random policy's -73.2 on the same episodes (a gain
of 19-20); at 300,000 env steps seed 0 reaches -42.7 to -43.2 (MAPPO, same budget: -47.9), at
60,000 only -65.1. The bar (``MARGIN`` above the random policy) is half the gain measured at
this budget: a MADDPG whose critic or actor update is broken stays at the random policy's level
or below it (its first updates make it worse). The budget was 300,000 until the slow suite
outgrew CI's 90 minutes on a slow machine.
"""

from __future__ import annotations

import pytest
from mlflow import MlflowClient

from jobs import stock_spread
from stlmarl.rllib.evaluation import episode_returns, random_policy

ENV_STEPS = 150_000
MARGIN = 10.0  # episode return (3 agents x 25 steps) above the random policy's


@pytest.mark.slow
def test_maddpg_learns_the_stock_simple_spread_past_a_random_policy(ray_session, tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    run_id, curve = stock_spread.train_and_evaluate(
        "maddpg", 0, ENV_STEPS, eval_episodes=50, runners=(2, 8), output=tmp_path / "runs"
    )
    greedy = MlflowClient(uri).get_run(run_id).data.metrics["eval/return"]
    floor = episode_returns(random_policy(5), stock_spread.make_stock_spread, episodes=50).mean()
    assert curve[-1][0] >= ENV_STEPS
    assert greedy > floor + MARGIN, f"greedy {greedy:.1f} against random {floor:.1f}"
