"""MADDPG's replay: RLlib's multi-agent episodes joined by env step into joint transitions.

A MADDPG critic ``Q_i(s, a_1..a_N)`` needs every agent's action *at the same env step*, and its
target needs every agent's next observation (for the target actors). RLlib batches per module, so
the join is done here, explicitly, once per sampled episode chunk (:func:`joint_steps`), and the
joint rows are what the buffer stores and samples (:class:`JointReplayBuffer`).

Why not RLlib's ``MultiAgentEpisodeReplayBuffer`` (Ray 2.61): it samples per module. With a
shared module the rows of all agents are concatenated and which rows belong to one env step is
lost; its ``replay_mode="synchronized"`` aligns rows by env step only with one module per agent,
its n-step action lookup carries a TODO that it "gets the wrong action", and no row carries the
other agents' next observations, which the target actors need.

Conventions (``N`` agents in the order of ``agents``, ``A`` actions, ``O`` observation width, ``S``
the critic's state width):

- Row ``k`` of a chunk is env step ``k`` (chunk-relative): ``obs[k, n]`` is what agent ``n`` saw
  before acting, ``action[k, n]`` what it did, ``reward[k, n]`` what it got for it (the STL reward
  when the callback rewrote the episode), ``next_*[k, n]`` its observation after the step.
- An agent absent at a step (not yet in, or gone) has ``acted = False``, zero observations, an
  all-ones mask and no action; the joint action gives it a zero one-hot.
- ``terminated[k, n]``: the agent's episode ended at this step by termination (no bootstrap);
  truncation bootstraps (the time limit is not a property of the state).
- ``next_present[k, n]``: agent ``n`` is in the scene after step ``k`` (it has an observation at
  env step ``k + 1`` and did not terminate at ``k``); the target joint action holds its target
  actor's action there, else zeros.
- Every agent acts at every env step it is present (simultaneous moves, as PettingZoo parallel
  envs do); an episode where one skips a step is refused with a ValueError.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from .env import OBSERVATION, STATE
from .shield_connector import ACTION_MASK

#: the joint columns (per env step, one entry per agent), their dtypes
JOINT_COLUMNS = {
    "obs": np.float32,
    "mask": bool,
    "state": np.float32,
    "acted": bool,
    "action": np.int64,
    "reward": np.float32,
    "terminated": bool,
    "next_obs": np.float32,
    "next_mask": bool,
    "next_state": np.float32,
    "next_present": bool,
}


def _observation_parts(observation: Mapping, n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``observation``, ``action_mask`` (all ones without a shield) and ``state`` of one
    observation dict, each ``[L, ...]``."""
    obs = np.asarray(observation[OBSERVATION], dtype=np.float32)
    mask = observation.get(ACTION_MASK)
    mask = np.ones((len(obs), n_actions), dtype=bool) if mask is None else np.asarray(mask) > 0.5
    return obs, mask, np.asarray(observation[STATE], dtype=np.float32)


def joint_steps(episode: MultiAgentEpisode, agents: Sequence[str], n_actions: int) -> dict[str, np.ndarray]:
    """The joint transitions of one (finalized) episode chunk: each column of
    :data:`JOINT_COLUMNS` as ``[T, N, ...]``, ``T = len(episode)`` (see the module doc)."""
    steps = len(episode)
    parts: dict[str, list] = {name: [None] * len(agents) for name in JOINT_COLUMNS}
    widths: dict[str, tuple] = {}
    for n, agent in enumerate(agents):
        single = episode.agent_episodes.get(agent)
        if single is None or len(single) == 0:
            continue
        lookup = episode.env_t_to_agent_t[agent]
        agent_t = list(lookup.data[lookup.lookback :])  # per env step 0..T: the agent's t or SKIP
        acted_at = [
            k
            for k, t in enumerate(agent_t[:steps])
            if t != MultiAgentEpisode.SKIP_ENV_TS_TAG and t - single.t_started < len(single)
        ]
        first = acted_at[0]
        expected = list(range(first, first + len(single)))
        own = [agent_t[k] - single.t_started for k in acted_at]
        following = [agent_t[k + 1] if k + 1 < len(agent_t) else None for k in acted_at]  # its next observation
        if acted_at != expected or own != list(range(len(single))) or following != [agent_t[k] + 1 for k in acted_at]:
            raise ValueError(
                f"MADDPG joins agents by env step and needs every agent to act at every env step it is present; "
                f"agent {agent!r} acted at env steps {acted_at} of a {steps}-step chunk"
            )
        obs, mask, state = _observation_parts(single.get_observations(), n_actions)
        rows = slice(first, first + len(single))
        widths.update(obs=obs.shape[1:], state=state.shape[1:])

        def column(values: np.ndarray, dtype, fill, rows=rows) -> np.ndarray:
            out = np.full((steps, *values.shape[1:]), fill, dtype=dtype)
            out[rows] = values
            return out

        length = len(single)
        terminated = np.zeros(length, dtype=bool)
        terminated[-1] = single.is_terminated
        parts["obs"][n] = column(obs[:-1], np.float32, 0.0)
        parts["mask"][n] = column(mask[:-1], bool, True)
        parts["state"][n] = column(state[:-1], np.float32, 0.0)
        parts["acted"][n] = column(np.ones(length, dtype=bool), bool, False)
        parts["action"][n] = column(np.asarray(single.get_actions(), dtype=np.int64), np.int64, 0)
        parts["reward"][n] = column(np.asarray(single.get_rewards(), dtype=np.float32), np.float32, 0.0)
        parts["terminated"][n] = column(terminated, bool, False)
        parts["next_obs"][n] = column(obs[1:], np.float32, 0.0)
        parts["next_mask"][n] = column(mask[1:], bool, True)
        parts["next_state"][n] = column(state[1:], np.float32, 0.0)
        parts["next_present"][n] = column(~terminated, bool, False)
        if first > 0:  # the agent came in at env step `first`: the step before leads to its first observation
            for name, values in (("next_obs", obs), ("next_mask", mask), ("next_state", state)):
                parts[name][n][first - 1] = values[0]
            parts["next_present"][n][first - 1] = True
    if not widths:
        raise ValueError(f"episode {episode.id_} has no steps of any of the agents {list(agents)}")
    out = {}
    for name, dtype in JOINT_COLUMNS.items():
        shape = widths.get(name.removeprefix("next_"), (n_actions,) if name.endswith("mask") else ())
        fill = True if name.endswith("mask") else 0
        columns = [c if c is not None else np.full((steps, *shape), fill, dtype=dtype) for c in parts[name]]
        out[name] = np.stack(columns, axis=1)
    return out


class JointReplayBuffer:
    """A uniform ring buffer of joint env steps (:func:`joint_steps` rows), at most ``capacity``.

    :meth:`sample` draws ``batch_size`` env steps (with replacement, as MADDPG's own buffer does,
    one draw shared by all agents) and gives each module the rows of its agents that acted there:
    per row the agent's own observation, mask, state, action, reward and termination, and the
    joint columns every critic needs (``joint_actions`` ``[B, N, A]`` one-hot, and every agent's
    next observation, mask and presence). A module shared by several agents gets their rows
    concatenated; ``agent_index`` says whose each row is."""

    def __init__(self, capacity: int, agents: Sequence[str], n_actions: int, *, seed: int = 0):
        if capacity < 1:
            raise ValueError(f"replay capacity must be at least 1, got {capacity}")
        self.capacity, self.agents, self.n_actions = int(capacity), list(agents), int(n_actions)
        self._rng = np.random.default_rng(seed)
        self._data: dict[str, np.ndarray] = {}
        self._next = 0  # the row the next env step goes to
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add_episodes(self, episodes: Iterable[MultiAgentEpisode]) -> int:
        """Store every env step of ``episodes`` (chunks from the env runners); the number stored."""
        added = 0
        for episode in episodes:
            if len(episode) == 0:
                continue
            added += self.add(joint_steps(episode, self.agents, self.n_actions))
        return added

    def add(self, steps: Mapping[str, np.ndarray]) -> int:
        """Store joint rows (columns ``[T, N, ...]``), overwriting the oldest when full."""
        count = len(steps["acted"])
        if not self._data:
            self._data = {
                name: np.zeros((self.capacity, *np.shape(values)[1:]), dtype=JOINT_COLUMNS[name])
                for name, values in steps.items()
            }
        for start in range(0, count, self.capacity):  # more than capacity at once: the last ones stay
            chunk = {name: values[start : start + self.capacity] for name, values in steps.items()}
            rows = (self._next + np.arange(len(chunk["acted"]))) % self.capacity
            for name, values in chunk.items():
                self._data[name][rows] = values
            self._next = int((rows[-1] + 1) % self.capacity)
            self.size = min(self.capacity, self.size + len(rows))
        return count

    def sample(self, batch_size: int, agent_modules: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
        """Per module id (``agent_modules[n]``: agent ``n``'s module) its rows of ``batch_size``
        env steps drawn uniformly (see the class doc)."""
        if self.size == 0:
            raise ValueError("cannot sample an empty replay buffer")
        index = self._rng.integers(self.size, size=batch_size)
        data = {name: values[index] for name, values in self._data.items()}
        joint_actions = np.eye(self.n_actions, dtype=np.float32)[data["action"]] * data["acted"][..., None]
        per_module: dict[str, list[dict[str, np.ndarray]]] = {}
        for n, module_id in enumerate(agent_modules):
            rows = data["acted"][:, n]
            per_module.setdefault(module_id, []).append(
                {
                    "obs": data["obs"][rows, n],
                    "mask": data["mask"][rows, n].astype(np.float32),
                    "state": data["state"][rows, n],
                    "actions": data["action"][rows, n],
                    "rewards": data["reward"][rows, n],
                    "terminateds": data["terminated"][rows, n].astype(np.float32),
                    "next_state": data["next_state"][rows, n],
                    "agent_index": np.full(int(rows.sum()), n, dtype=np.int64),
                    "joint_actions": joint_actions[rows],
                    "next_obs_all": data["next_obs"][rows],
                    "next_mask_all": data["next_mask"][rows].astype(np.float32),
                    "next_present": data["next_present"][rows].astype(np.float32),
                }
            )
        return {
            module_id: {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
            for module_id, parts in per_module.items()
        }
