"""The STL reward and the episode metrics, as one RLlib callback.

Each step, right after the env step (``on_episode_step``), every agent's STL reward is computed
from the step's ``stl_signals`` over its partial trajectory (:class:`stlmarl.metrics.EpisodeScore`,
kept in ``episode.custom_data["stl_score"]``). Reward mode ``stl`` writes it into the episode
(``MultiAgentEpisode.set_rewards``), so GAE trains on it; mode ``baseline`` leaves the env's
hand-engineered reward. Both log the STL return, so methods compare on one scale.

Per finished episode it logs (mean over the iteration's episodes): ``stl_return``,
``stl_return/<agent>``, ``safety_rate``, ``collisions``, ``arrivals``, ``mean_wait``,
``satisfaction/<formula>`` and, from the shield connector, ``shield/interventions``,
``shield/fallbacks`` and ``shield/removed``. RLlib reports them under ``result["env_runners"]``.

How to use::

    config.callbacks(callbacks_class=stl_callbacks("envs/specs/traffic_jam.yaml", reward="stl"))
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

from stlmarl.metrics import SHIELD_KEY, EpisodeScore, ShieldTally
from stlmarl.stl import load_spec

REWARD_MODES = ("stl", "baseline")
SCORE_KEY = "stl_score"


class STLCallbacks(RLlibCallback):
    """STL reward (mode ``stl``) or STL scoring only (mode ``baseline``), plus episode metrics."""

    def __init__(self, spec: str | Path, reward: str = "stl"):
        super().__init__()
        if reward not in REWARD_MODES:
            raise ValueError(f"reward mode must be one of {list(REWARD_MODES)}, got {reward!r}")
        self.spec = load_spec(spec)
        self.reward_mode = reward

    def on_episode_start(self, *, episode, env=None, env_index: int = 0, **kwargs) -> None:
        agents = env.envs[env_index].unwrapped.possible_agents
        score = EpisodeScore(self.spec, agents)
        score.start(episode.get_infos(-1))
        episode.custom_data[SCORE_KEY] = score

    def on_episode_step(self, *, episode, **kwargs) -> None:
        rewards = episode.custom_data[SCORE_KEY].step(episode.get_infos(-1))
        if self.reward_mode == "stl":
            episode.set_rewards(new_data=rewards, at_indices=-1)

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
        score: EpisodeScore = episode.custom_data[SCORE_KEY]
        score.shield = episode.custom_data.get(SHIELD_KEY, ShieldTally())
        if metrics_logger is not None:
            for key, value in score.summary().items():
                metrics_logger.log_value(key, value, reduce="mean")


def _make(spec: str, reward: str) -> STLCallbacks:
    return STLCallbacks(spec, reward)


def stl_callbacks(spec: str | Path, *, reward: str = "stl") -> Any:
    """The ``callbacks_class`` for ``AlgorithmConfig.callbacks``: a picklable factory."""
    if reward not in REWARD_MODES:
        raise ValueError(f"reward mode must be one of {list(REWARD_MODES)}, got {reward!r}")
    return functools.partial(_make, str(spec), reward)
