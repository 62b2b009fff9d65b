"""The STL safety shield as an RLlib env-to-module connector: an ``action_mask`` per observation.

Each agent's observation dict gets ``action_mask`` (float32 ``[n_actions]``, 1 = allowed), computed
by :class:`stlmarl.shield.Shield` from its env's current scene, and written back *into the
episode* (that is what RLlib's :class:`MultiAgentObservationPreprocessor` does), so the learner
sees the same masks when it recomputes log-probabilities and entropy. The masking module
(:mod:`stlmarl.rllib.mappo`) adds ``log(mask)`` to the logits. An agent's last observation, after
it has terminated or been truncated, gets an all-ones mask: no action is taken from it, and an
all-zero mask would give NaN logits in the learner's batch. The shield's CBF-QP corrections are
not available here: the mask is computed in one batched pass without them, and RLlib's env
runner has no path for a corrected low-level control (``mappo_config`` refuses
``shield_correction=True``).

The env runner's sub-env ``i`` steps episode ``i``; the connector checks that the observation it
masks is the one that env returned, so a change in RLlib's bookkeeping fails loudly, not silently.
Per episode it counts interventions, fallbacks and removed actions in a
:class:`stlmarl.metrics.ShieldTally` in ``episode.custom_data[SHIELD_KEY]`` (the connector runs
before ``on_episode_start`` at a reset, so the episode's score cannot hold it yet); the STL
callback logs them when the episode ends.

How to use::

    config.env_runners(env_to_module_connector=shield_connector(spec_path))
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.connectors.env_to_module.observation_preprocessor import MultiAgentObservationPreprocessor
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.utils.annotations import override

from stlmarl.metrics import SHIELD_KEY, ShieldTally
from stlmarl.shield import Shield
from stlmarl.stl import load_spec

from .env import OBSERVATION, ParallelEnvAdapter

ACTION_MASK = "action_mask"


class ShieldConnector(MultiAgentObservationPreprocessor):
    """Adds the shield's ``action_mask`` to every agent's observation (see the module doc)."""

    def __init__(
        self,
        input_observation_space: gym.Space | None = None,
        input_action_space: gym.Space | None = None,
        *,
        env: Any = None,
        spec: str | Path,
        gamma: float | None = None,
        **kwargs,
    ):
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self._adapters: list[ParallelEnvAdapter] = []
        self._shields: list[Shield] = []
        if env is not None:
            adapters = [sub_env.unwrapped for sub_env in getattr(env, "envs", [env])]
            for adapter in adapters:
                if not isinstance(adapter, ParallelEnvAdapter):
                    raise TypeError(f"the shield connector needs ParallelEnvAdapter envs; got {type(adapter).__name__}")
            self._adapters = adapters
            self._shields = build_shields(spec, [adapter.env for adapter in adapters], gamma)
        self._spec, self._gamma = str(spec), gamma
        self._episode_env: dict[int, int] = {}
        self._step_masks: tuple[np.ndarray, np.ndarray] | None = None  # this call's [E, N, A], [E, N]

    @override(ConnectorV2)
    def get_ctor_args_and_kwargs(self) -> tuple[tuple, dict[str, Any]]:
        """What a checkpoint records to rebuild this connector: the spec and ``gamma``, not the
        live env (a vector env holding a generator, which cannot be pickled: checkpoints of a
        training with no remote runners, whose local runner is saved, failed on it). Rebuilt
        from a checkpoint alone it has no sub-envs, and refuses to mask an episode (it raises)
        until an env runner builds it with its env."""
        return (), {"spec": self._spec, "gamma": self._gamma}

    @override(ConnectorV2)
    def recompute_output_observation_space(self, input_observation_space, input_action_space) -> gym.Space:
        spaces = {}
        for agent, space in input_observation_space.spaces.items():
            n_actions = input_action_space[agent].n
            mask = gym.spaces.Box(0.0, 1.0, (n_actions,), dtype=np.float32)
            spaces[agent] = gym.spaces.Dict({**space.spaces, ACTION_MASK: mask})
        return gym.spaces.Dict(spaces)

    @override(MultiAgentObservationPreprocessor)
    def __call__(self, *, episodes: list[MultiAgentEpisode], **kwargs) -> Any:
        # The runner passes its ongoing episodes in sub-env order (one per sub-env); done episodes
        # come on their own, and only need all-ones masks.
        aligned = len(episodes) == len(self._adapters)
        self._episode_env = {id(ep): i for i, ep in enumerate(episodes)} if aligned else {}
        self._step_masks = None  # computed for all sub-envs at once when the first is needed
        return super().__call__(episodes=episodes, **kwargs)

    def _all_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Every sub-env's mask and fallback flags (:func:`env_masks`), once per call."""
        if self._step_masks is None:
            self._step_masks = env_masks(self._shields, [adapter.env for adapter in self._adapters])
        return self._step_masks

    @override(MultiAgentObservationPreprocessor)
    def preprocess(self, observations: dict[str, dict], episode: MultiAgentEpisode) -> dict[str, dict]:
        live = [a for a in observations if not episode.agent_episodes[a].is_done]
        masks = {}
        if live:
            masks = self._live_masks(live, observations, episode)
        out = {}
        for agent, obs in observations.items():
            mask = masks.get(agent)
            if mask is None:
                mask = np.ones(self.observation_space[agent][ACTION_MASK].shape, dtype=np.float32)
            out[agent] = {**obs, ACTION_MASK: mask}
        return out

    def _live_masks(self, live: list[str], observations: dict, episode: MultiAgentEpisode) -> dict[str, np.ndarray]:
        index = self._episode_env.get(id(episode))
        if index is None:
            raise RuntimeError(
                "shield connector: an ongoing episode did not come in sub-env order; RLlib's env runner "
                "changed how it calls env-to-module connectors (this code follows Ray 2.61)"
            )
        adapter = self._adapters[index]
        probe = live[0]
        if not np.array_equal(observations[probe][OBSERVATION], adapter.last_observations[probe][OBSERVATION]):
            raise RuntimeError(f"shield connector: episode {episode.id_} is not the episode of sub-env {index}")
        mask, fell_back = self._all_masks()
        masks, removed, fallbacks = agent_rows(mask[index], fell_back[index], adapter.possible_agents, live)
        episode.custom_data.setdefault(SHIELD_KEY, ShieldTally()).add(removed, fallbacks)
        return masks


def build_shields(spec: str | Path, envs: list[Any], gamma: float | None = None) -> list[Shield]:
    """One :class:`~stlmarl.shield.Shield` per PettingZoo env of ``envs`` (each must offer
    ``snapshot()`` and ``scenario_model()``), all from the spec at ``spec``."""
    parsed = load_spec(spec)
    shields = []
    for env in envs:
        if not hasattr(env, "scenario_model") or not hasattr(env, "snapshot"):
            raise TypeError(f"the shield needs an env with snapshot() and scenario_model(); got {type(env).__name__}")
        shields.append(Shield(parsed, env.scenario_model(), gamma=gamma))
    return shields


def env_masks(
    shields: list[Shield], envs: list[Any], scenes: tuple[list[Any], Any] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The masks ``bool [E, N, A]`` and fallback flags ``bool [E, N]`` of the current scenes of
    ``envs`` (PettingZoo envs, one shield each; ``scenes``: their snapshots and those stacked,
    where the caller holds them): one batched shield pass when the scenario model can stack the
    scenes (``model.stack``), else one pass per env."""
    if scenes is not None:
        return shields[0].mask_batch(*scenes)
    snapshots = [env.snapshot() for env in envs]
    if hasattr(shields[0].model, "stack"):
        try:
            stacked = shields[0].model.stack(snapshots)
        except ValueError:  # sub-envs of different scenes do not stack: one pass each
            stacked = None
        if stacked is not None:
            return shields[0].mask_batch(snapshots, stacked)
    masks = [shield.mask(snap) for shield, snap in zip(shields, snapshots, strict=True)]
    return np.stack(masks), np.stack([shield.fell_back for shield in shields])


def shield_settings(factory: Any) -> dict[str, Any] | None:
    """The spec and ``gamma`` of an ``env_to_module_connector`` built by :func:`shield_connector`
    (``{"spec": ..., "gamma": ...}``), or None for any other factory."""
    if isinstance(factory, functools.partial) and factory.func is _make_shield_connector:
        return dict(factory.keywords)
    return None


def agent_rows(
    mask: np.ndarray, fell_back: np.ndarray, possible_agents: list[str], agents: list[str]
) -> tuple[dict[str, np.ndarray], dict[str, int], dict[str, bool]]:
    """Per agent of ``agents``: its row of ``mask`` ``[N, A]`` (float32), the actions removed and
    its fallback flag (rows in ``possible_agents`` order)."""
    rows = {a: i for i, a in enumerate(possible_agents)}
    masks = {a: mask[rows[a]].astype(np.float32) for a in agents}
    removed = {a: int((~mask[rows[a]]).sum()) for a in agents}
    fallbacks = {a: bool(fell_back[rows[a]]) for a in agents}
    return masks, removed, fallbacks


def _make_shield_connector(env, spaces, device, *, spec: str, gamma: float | None):
    return ShieldConnector(env=env, spec=spec, gamma=gamma)


def shield_connector(spec: str | Path, *, gamma: float | None = None):
    """The ``env_to_module_connector`` factory for ``AlgorithmConfig.env_runners`` (picklable)."""
    return functools.partial(_make_shield_connector, spec=str(spec), gamma=gamma)
