"""The STL reward and the episode metrics, as one RLlib callback.

Each step, right after the env step (``on_episode_step``), every agent's STL reward is computed
from the step's ``stl_signals`` over its partial trajectory (:class:`stlmarl.metrics.EpisodeScore`,
kept in ``episode.custom_data["stl_score"]``; batched over a runner's sub-envs), with the spec's
``at_end`` formulas at each agent's last step (its ``SingleAgentEpisode`` done). Reward mode
``stl`` writes it into the episode (``MultiAgentEpisode.set_rewards``), so GAE trains on it;
mode ``baseline`` leaves the env's hand-engineered reward. Both log the STL return, so methods compare on one scale.

Per finished episode it logs (mean over the iteration's episodes): ``stl_return``,
``stl_return/<agent>``, ``safety_rate``, ``collisions``, ``arrivals``, ``mean_wait``,
``step_satisfaction/<formula>``, the scenario's own metrics (``flags``: ``envs.scenarios.Scenario``)
and, from the shield connector, ``shield/interventions``, ``shield/fallbacks`` and
``shield/removed``: every key of :meth:`stlmarl.metrics.EpisodeScore.summary`, under
:data:`stlmarl.metrics.EPISODE_METRICS` (RLlib reports them under
``result["env_runners"][EPISODE_METRICS]``).

How to use::

    scenario = get_scenario("traffic_jam")  # envs.scenarios
    config.callbacks(callbacks_class=stl_callbacks(scenario.spec_path, reward="stl", flags=scenario.flags))
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from ray.rllib.callbacks.callbacks import RLlibCallback

from stlmarl.methods import REWARDS
from stlmarl.metrics import EPISODE_METRICS, SHIELD_KEY, EpisodeScore, ShieldTally
from stlmarl.stl import load_spec, score_windows

SCORE_KEY = "stl_score"


class STLCallbacks(RLlibCallback):
    """STL reward (mode ``stl``) or STL scoring only (mode ``baseline``), plus episode metrics.

    The rewards of one vector-env step are computed together: ``on_episode_step`` records each
    sub-env's signals, and the windows are scored in one batched evaluation
    (:func:`stlmarl.stl.score_windows`) at the step's last sub-env or at an ``on_episode_end``,
    whichever comes first. RLlib's env runner makes these calls for sub-envs ``0 .. num_envs - 1``
    in order after every vector step, so every reward is written before the runner moves on
    (``tests/callbacks`` checks every step of several envs); should that order change, the next
    step of an unscored episode raises instead of writing a reward to the wrong step.
    """

    def __init__(self, spec: str | Path, reward: str = "stl", flags: tuple[str, ...] = ()):
        super().__init__()
        if reward not in REWARDS:
            raise ValueError(f"reward mode must be one of {list(REWARDS)}, got {reward!r}")
        self.spec = load_spec(spec)
        self.reward_mode = reward
        self.flags = tuple(flags)
        #: steps recorded but not yet scored: (episode, its score, the agents present)
        self._pending: list[tuple[Any, EpisodeScore, np.ndarray]] = []

    def on_episode_start(self, *, episode, env=None, env_index: int = 0, env_runner=None, **kwargs) -> None:
        agents = env.envs[env_index].unwrapped.possible_agents
        score = EpisodeScore(self.spec, agents, flags=self.flags)
        score.start(latest_infos(episode, env_runner, env_index))
        episode.custom_data[SCORE_KEY] = score
        self._flush_after(env, env_index)

    def on_episode_step(self, *, episode, env=None, env_index: int = 0, env_runner=None, **kwargs) -> None:
        score: EpisodeScore = episode.custom_data[SCORE_KEY]
        if any(pending is score for _, pending, _ in self._pending):  # its -1 is now the new step
            raise RuntimeError(
                "the STL reward of an episode's previous step was never written: RLlib no longer "
                "calls on_episode_step for sub-envs 0 .. num_envs - 1 after each vector step"
            )
        infos = latest_infos(episode, env_runner, env_index)
        ended = [a for a in infos if episode.is_done or episode.agent_episodes[a].is_done]
        self._pending.append((episode, score, score.push(infos, ended)))
        self._flush_after(env, env_index)

    def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
        self._flush()
        score: EpisodeScore = episode.custom_data[SCORE_KEY]
        score.shield = episode.custom_data.get(SHIELD_KEY, ShieldTally())
        if metrics_logger is not None:
            for key, value in score.summary().items():
                metrics_logger.log_value((EPISODE_METRICS, key), value, reduce="mean")

    def _flush_after(self, env, env_index: int) -> None:
        """Score the pending steps if ``env_index`` is the vector step's last sub-env."""
        if env_index >= getattr(env, "num_envs", 1) - 1:
            self._flush()

    def _flush(self) -> None:
        """Score every pending step in one batched evaluation and write the rewards."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        scores = score_windows([score.window for _, score, _ in pending])
        # difference rewards (the spec's credit: difference): the counterfactual windows, batched too
        counterfactuals = (
            score_windows([score.credit.window for _, score, _ in pending])
            if self.spec.credit == "difference"
            else [None] * len(pending)
        )
        for (episode, score, present), (reward, robustness), counterfactual in zip(
            pending, scores, counterfactuals, strict=True
        ):
            rewards = score.apply(present, reward, robustness, counterfactual)
            if self.reward_mode == "stl":
                episode.set_rewards(new_data=rewards, at_indices=-1)


def latest_infos(episode, env_runner, env_index: int) -> dict[str, Any]:
    """The infos of the episode's latest step (its reset or step): those the batched sampler
    just added to it (its ``step_infos``, per sub-env: no lookup in the episode's buffers),
    else ``episode.get_infos(-1)``; the same dict either way."""
    step_infos = getattr(env_runner, "step_infos", None)
    return episode.get_infos(-1) if step_infos is None else step_infos[env_index]


def _make(spec: str, reward: str, flags: tuple[str, ...] = ()) -> STLCallbacks:
    return STLCallbacks(spec, reward, flags)


def stl_callbacks(spec: str | Path, *, reward: str = "stl", flags: tuple[str, ...] = ()) -> Any:
    """The ``callbacks_class`` for ``AlgorithmConfig.callbacks``: a picklable factory. ``flags``:
    the scenario's info flags to report (``envs.scenarios.Scenario.flags``)."""
    if reward not in REWARDS:
        raise ValueError(f"reward mode must be one of {list(REWARDS)}, got {reward!r}")
    return functools.partial(_make, str(spec), reward, tuple(flags))
