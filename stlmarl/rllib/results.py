"""RLlib result dicts -> the platform's flat, stable metric names (``train/...``, ``learner/...``).

| name | from |
| --- | --- |
| ``train/<key>`` | every episode metric the STL callback logs (:mod:`callbacks.stl`, under |
| | :data:`stlmarl.metrics.EPISODE_METRICS`), e.g. ``train/stl_return``, ``train/stl_return/agent_0`` |
| ``train/return``, ``train/episode_length`` | RLlib's episode return (the reward trained on) and length |
| ``learner/<module>/<key>`` | PPO's losses, entropy, KL, gradient norm |
| ``train/env_runner_restarts`` | env runners restarted after a failure so far (RLlib's fault tolerance) |
| ``train/env_runners_healthy`` | remote env runners healthy now |
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from typing import Any

from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    FAULT_TOLERANCE_STATS,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
)

from stlmarl.metrics import EPISODE_METRICS

#: PPO's and A2C's learner stats, then MADDPG's (stlmarl.rllib.maddpg)
LEARNER_KEYS = (
    "policy_loss",
    "vf_loss",
    "entropy",
    "mean_kl_loss",
    "gradients_default_optimizer_global_norm",
    "critic_loss",
    "actor_loss",
    "q_mean",
    "q_target_mean",
)


def env_steps(result: Mapping[str, Any], previous: int = 0) -> int:
    """Env steps sampled so far (the x axis of every curve); ``previous`` (the last iteration's)
    where the result has no count: an iteration whose only env runner failed reports none."""
    count = result.get(ENV_RUNNER_RESULTS, {}).get(NUM_ENV_STEPS_SAMPLED_LIFETIME)
    return previous if count is None else max(int(count), previous)


#: how long a training may sample no env step at all before it is stopped: its env runners keep
#: failing (RLlib's fault tolerance would go on restarting them, iteration after empty iteration;
#: a restart itself takes seconds: RESTART_DELAY_S plus a new actor process)
STALL_TIMEOUT_S = 120.0


class SamplingStalledError(RuntimeError):
    """The env runners sampled nothing for :data:`STALL_TIMEOUT_S`."""


def progress(result: Mapping[str, Any], previous: int, stalled_since: float | None) -> tuple[int, float | None]:
    """``(env steps so far, since when (monotonic s) no new env step was sampled, or None)`` after
    ``result``; raises :class:`SamplingStalledError` once that lasts :data:`STALL_TIMEOUT_S`."""
    steps = env_steps(result, previous)
    if steps > previous:
        return steps, None
    now = time.monotonic()
    stalled_since = now if stalled_since is None else stalled_since
    if now - stalled_since >= STALL_TIMEOUT_S:
        restarts = result.get(FAULT_TOLERANCE_STATS, {}).get("num_remote_worker_restarts", 0)
        raise SamplingStalledError(
            f"no env step sampled for {now - stalled_since:.0f} s ({restarts} env runner restarts so far): the env "
            "fails every time; its error is in the env runners' log above"
        )
    return steps, stalled_since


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
    picked = [(f"train/{k}", v) for k, v in runners.get(EPISODE_METRICS, {}).items()]
    for ours, theirs in (("train/return", "episode_return_mean"), ("train/episode_length", "episode_len_mean")):
        if theirs in runners:
            picked.append((ours, runners[theirs]))
    episodes = {k: v for k, v in _numbers(picked).items() if math.isfinite(v)}
    learner = []
    for module, stats in result.get(LEARNER_RESULTS, {}).items():
        if isinstance(stats, Mapping):
            learner += [(f"learner/{module}/{k}", stats[k]) for k in LEARNER_KEYS if k in stats]
    faults = result.get(FAULT_TOLERANCE_STATS, {})
    health = [
        ("train/env_runner_restarts", faults.get("num_remote_worker_restarts")),
        ("train/env_runners_healthy", faults.get("num_healthy_workers")),
    ]
    return {**episodes, **_numbers(learner), **_numbers(h for h in health if h[1] is not None)}
