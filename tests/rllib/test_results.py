"""The iteration metrics' names and what NaN means in them."""

from __future__ import annotations

import math

from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, LEARNER_RESULTS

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
