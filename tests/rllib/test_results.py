"""The iteration metrics' names and what NaN means in them."""

from __future__ import annotations

import math

from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, LEARNER_RESULTS

from stlmarl.metrics import EPISODE_METRICS
from stlmarl.rllib.results import flat_metrics


def test_episode_metrics_of_an_iteration_without_episodes_are_absent_but_a_nan_loss_stays():
    result = {
        ENV_RUNNER_RESULTS: {"episode_len_mean": math.nan, "episode_return_mean": 3.5},
        LEARNER_RESULTS: {"shared": {"vf_loss": math.nan, "policy_loss": 0.25}},
    }
    metrics = flat_metrics(result)
    assert "train/episode_length" not in metrics  # no episode ended: absent, not NaN
    assert metrics["train/return"] == 3.5
    assert math.isnan(metrics["learner/shared/vf_loss"])  # tracking warns about this one
    assert metrics["learner/shared/policy_loss"] == 0.25


def test_every_episode_metric_the_callback_logs_is_kept_and_nothing_else_of_the_runners():
    result = {
        ENV_RUNNER_RESULTS: {
            EPISODE_METRICS: {"stl_return": -3.0, "step_satisfaction/reach": 0.5, "a_metric_added_later": 2.0},
            "num_env_steps_sampled": 256,  # RLlib's own counters: not episode metrics
            "stl_return": 99.0,  # outside the namespace: not ours
        }
    }
    metrics = flat_metrics(result)
    assert {k: v for k, v in metrics.items() if k.startswith("train/")} == {
        "train/stl_return": -3.0,
        "train/step_satisfaction/reach": 0.5,
        "train/a_metric_added_later": 2.0,
    }
