"""RLlib result dicts -> the platform's flat, stable metric names (``train/...``, ``learner/...``).

| name | from |
| --- | --- |
| ``train/<key>`` | the STL callback's episode metrics (:mod:`callbacks.stl`), e.g. |
| | ``train/stl_return``, ``train/stl_return/agent_0``, ``train/safety_rate`` |
| ``train/return``, ``train/episode_length`` | RLlib's episode return (the reward trained on) and length |
| ``learner/<module>/<key>`` | PPO's losses, entropy, KL, gradient norm |
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, LEARNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

#: keys the STL callback logs per episode (prefixes for the per-agent / per-formula families)
EPISODE_KEYS = (
    "stl_return",
    "safety_rate",
    "collisions",
    "arrivals",
    "arrival_rate",
    "mean_wait",
    "visited_first",
    "covered_second",
    "shield/interventions",
    "shield/fallbacks",
    "shield/fallback_share",
    "shield/removed",
)
EPISODE_PREFIXES = ("stl_return/", "satisfaction/")
LEARNER_KEYS = ("policy_loss", "vf_loss", "entropy", "mean_kl_loss", "gradients_default_optimizer_global_norm")


def env_steps(result: Mapping[str, Any]) -> int:
    """Env steps sampled so far (the x axis of every curve)."""
    return int(result[ENV_RUNNER_RESULTS].get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0))


def _numbers(items: Iterable[tuple[str, Any]]) -> dict[str, float]:
    out = {}
    for key, value in items:
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            continue
    return out


def flat_metrics(result: Mapping[str, Any]) -> dict[str, float]:
    """The iteration's metrics under the platform's names. Episode metrics are absent when no
    episode ended (RLlib then reports NaN: that means "none", not a broken number); a learner's
    NaN stays, so that tracking warns about it."""
    runners = result.get(ENV_RUNNER_RESULTS, {})
    picked = [(f"train/{k}", v) for k, v in runners.items() if k in EPISODE_KEYS or k.startswith(EPISODE_PREFIXES)]
    for ours, theirs in (("train/return", "episode_return_mean"), ("train/episode_length", "episode_len_mean")):
        if theirs in runners:
            picked.append((ours, runners[theirs]))
    episodes = {k: v for k, v in _numbers(picked).items() if math.isfinite(v)}
    learner = []
    for module, stats in result.get(LEARNER_RESULTS, {}).items():
        if isinstance(stats, Mapping):
            learner += [(f"learner/{module}/{k}", stats[k]) for k in LEARNER_KEYS if k in stats]
    return {**episodes, **_numbers(learner)}
