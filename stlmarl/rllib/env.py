"""PettingZoo ``ParallelEnv`` -> RLlib ``MultiAgentEnv``, with the critic's global state.

Observations become ``{"observation": <the env's>, "state": <env.state() ++ one-hot agent id>}``
(``state`` only with ``critic_state=True``), so a centralized critic can read the global state
and still tell agents apart when parameters are shared. Agent order is the env's
``possible_agents`` order, fixed (RLlib's own PettingZoo wrapper builds it from a set). An agent
that terminates or truncates gets its last observation, reward and done flag in that step and
then leaves the episode; ``__all__`` is set once no agent is left.

>>> from stlmarl.rllib.env import ParallelEnvAdapter
>>> env = ParallelEnvAdapter(envs.traffic_jam.parallel_env(n_agents=3))
>>> obs, infos = env.reset(seed=0)       # obs["agent_0"]["observation"], obs["agent_0"]["state"]
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.tune.registry import register_env

OBSERVATION, STATE = "observation", "state"


class ParallelEnvAdapter(MultiAgentEnv):
    """An RLlib multi-agent env over a PettingZoo parallel env (``self.env``)."""

    def __init__(self, env: ParallelEnv, *, critic_state: bool = True, seed_key: tuple[int, ...] | None = None):
        super().__init__()
        self.env = env
        #: with a key, a seeded reset uses ``SeedSequence([*seed_key, seed])`` instead of RLlib's
        #: seed (which is ``config.seed + worker index + sub-env index``: two runs one seed apart,
        #: or two sub-envs of one run, would replay the same episodes)
        self.seed_key = seed_key
        self.critic_state = bool(critic_state)
        self.possible_agents = list(env.possible_agents)
        self.agents = []
        n = len(self.possible_agents)
        self._one_hot = {a: np.eye(n, dtype=np.float32)[i] for i, a in enumerate(self.possible_agents)}
        spaces = {}
        for agent in self.possible_agents:
            parts = {OBSERVATION: env.observation_space(agent)}
            if self.critic_state:
                state_space = getattr(env, "state_space", None)
                if state_space is None:
                    raise TypeError(f"{type(env).__name__} has no state_space: a centralized critic needs state()")
                low = np.concatenate([np.broadcast_to(state_space.low, state_space.shape), np.zeros(n)])
                high = np.concatenate([np.broadcast_to(state_space.high, state_space.shape), np.ones(n)])
                parts[STATE] = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
            spaces[agent] = gym.spaces.Dict(parts)
        self.observation_spaces = spaces
        self.action_spaces = {a: env.action_space(a) for a in self.possible_agents}
        #: the observations returned last, per agent (read by the shield connector to check that
        #: the episode it masks is this env's)
        self.last_observations: dict[str, dict[str, np.ndarray]] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and self.seed_key is not None:
            seed = int(np.random.SeedSequence([*self.seed_key, seed]).generate_state(1)[0])
        observations, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return self._wrap(observations), {a: infos.get(a, {}) for a in observations}

    def step(self, action_dict: dict[str, Any]):
        observations, rewards, terminations, truncations, infos = self.env.step(
            {a: action_dict[a] for a in self.agents if a in action_dict}
        )
        self.agents = list(self.env.agents)
        terminateds = {a: bool(v) for a, v in terminations.items()}
        truncateds = {a: bool(v) for a, v in truncations.items()}
        terminateds["__all__"] = not self.agents and all(terminateds.get(a, False) for a in observations)
        truncateds["__all__"] = not self.agents and not terminateds["__all__"]
        rewards = {a: float(r) for a, r in rewards.items()}
        return self._wrap(observations), rewards, terminateds, truncateds, {a: infos.get(a, {}) for a in observations}

    def _wrap(self, observations: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        if self.critic_state:
            state = np.asarray(self.env.state(), dtype=np.float32)
            out = {
                a: {OBSERVATION: np.asarray(o, dtype=np.float32), STATE: np.concatenate([state, self._one_hot[a]])}
                for a, o in observations.items()
            }
        else:
            out = {a: {OBSERVATION: np.asarray(o, dtype=np.float32)} for a, o in observations.items()}
        self.last_observations = out
        return out

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()


class AdapterBatch:
    """Sub-envs of one vector env stepped as one batch: :class:`ParallelEnvAdapter` s over
    PettingZoo envs whose class offers ``batched(envs)`` (an env-side batch:
    :class:`envs.mpe.batched.MPEBatch`). :meth:`step` and :meth:`reset` give what each
    adapter's own ``step`` and unseeded ``reset`` would (``tests/rllib/test_env_batch.py``); after
    an adapter's own (seeded) reset, :meth:`loaded`. Every agent of every env acts each step, and
    an env's agents end together."""

    def __init__(self, adapters: list[ParallelEnvAdapter], batch: Any):
        self.adapters, self.batch = adapters, batch
        self.agents = list(adapters[0].possible_agents)
        self.critic_state = adapters[0].critic_state
        n = len(self.agents)
        self._one_hot = np.eye(n, dtype=np.float32)

    def loaded(self, index: int) -> None:
        """Adapter ``index`` was reset: its new scene enters the batch."""
        self.batch.load(index)

    def scenes(self, indices: list[int]) -> tuple[list[Any], Any]:
        """The shield's view of the current scenes of sub-envs ``indices``: one snapshot each,
        and all of them stacked along a leading env axis."""
        return [self.batch.snapshot(index) for index in indices], self.batch.stacked(indices)

    def reset(self, indices: list[int]) -> list[tuple[dict, dict]]:
        """New episodes in sub-envs ``indices`` (unseeded, as RLlib resets a finished sub-env),
        their frames computed together: per sub-env ``(observations, infos)`` as
        :meth:`ParallelEnvAdapter.reset` returns them."""
        observations, infos = self.batch.reset(indices)
        wrapped = self._wrap(observations, observations.reshape(len(indices), -1), indices)
        for index in indices:
            self.adapters[index].agents = list(self.agents)
        return list(zip(wrapped, infos, strict=True))

    def step(self, actions: list[dict[str, Any]]) -> list[tuple]:
        """Every sub-env one step: per sub-env, ``(observations, rewards, terminateds,
        truncateds, infos)`` as :meth:`ParallelEnvAdapter.step` returns them."""
        agents = self.agents
        chosen = np.array([[int(action[a]) for a in agents] for action in actions])
        out = self.batch.step(chosen)
        rewards, truncated = out.rewards.tolist(), out.truncated.tolist()
        wrapped = self._wrap(out.observations, out.state, range(len(self.adapters)))
        results = []
        for index, adapter in enumerate(self.adapters):
            ended = truncated[index]
            terminateds = dict.fromkeys(agents, False)
            truncateds = dict.fromkeys(agents, ended)
            terminateds["__all__"], truncateds["__all__"] = False, ended
            if ended:
                adapter.agents = []
                self.batch.end(index)
            results.append(
                (
                    wrapped[index],
                    dict(zip(agents, rewards[index], strict=True)),
                    terminateds,
                    truncateds,
                    out.infos[index],
                )
            )
        return results

    def _wrap(self, observations: np.ndarray, state: np.ndarray, indices) -> list[dict[str, dict[str, np.ndarray]]]:
        """Per sub-env of ``indices``: its agents' observation dicts (``observations`` ``[k, N,
        obs_dim]``, ``state`` ``[k, S]``), as :meth:`ParallelEnvAdapter._wrap` makes them; each
        adapter's ``last_observations`` set."""
        agents = self.agents
        if self.critic_state:
            k, n = observations.shape[:2]
            states = np.concatenate(
                [
                    np.broadcast_to(state[:, None, :], (k, n, state.shape[-1])),
                    np.broadcast_to(self._one_hot, (k, n, n)),
                ],
                axis=-1,
            )
        out = []
        for row, index in enumerate(indices):
            if self.critic_state:
                wrapped = {a: {OBSERVATION: observations[row, i], STATE: states[row, i]} for i, a in enumerate(agents)}
            else:
                wrapped = {a: {OBSERVATION: observations[row, i]} for i, a in enumerate(agents)}
            self.adapters[index].last_observations = wrapped
            out.append(wrapped)
        return out


def adapter_batch(adapters: list[ParallelEnvAdapter]) -> AdapterBatch | None:
    """The sub-envs as one :class:`AdapterBatch`, or None where they do not batch (an env class
    without ``batched``, envs of different classes, or a batch that refuses them)."""
    kinds = {type(adapter.env) for adapter in adapters}
    batched = getattr(next(iter(kinds)), "batched", None) if len(kinds) == 1 else None
    if batched is None or len({adapter.critic_state for adapter in adapters}) != 1:
        return None
    try:
        return AdapterBatch(adapters, batched([adapter.env for adapter in adapters]))
    except ValueError:
        return None


def register_scenario_env(name: str, make_env: Callable[..., ParallelEnv]) -> None:
    """Register ``name`` with RLlib. ``env_config`` keys are ``make_env``'s keywords, plus
    ``critic_state`` (bool, default True) and ``run_seed`` (int): each sub-env then draws its
    episodes from its own stream ``(run_seed, worker index, sub-env number)``, disjoint across
    runs, workers and sub-envs."""
    counter = itertools.count()

    def creator(env_config: dict) -> ParallelEnvAdapter:
        config = dict(env_config)
        critic_state = bool(config.pop("critic_state", True))
        run_seed = config.pop("run_seed", None)
        seed_key = None
        if run_seed is not None:
            seed_key = (int(run_seed), int(getattr(env_config, "worker_index", 0) or 0), next(counter))
        return ParallelEnvAdapter(make_env(**config), critic_state=critic_state, seed_key=seed_key)

    register_env(name, creator)
