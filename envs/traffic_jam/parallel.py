"""Traffic-jam as a PettingZoo ``ParallelEnv`` over :class:`~envs.traffic_jam.core.TrafficJamEnv`.

| | |
| --- | --- |
| agents | ``agent_0`` .. ``agent_{n-1}`` (3; 6 in Expansion) |
| actions | Discrete(4 + l): keep, left, right, brake, l throttle levels |
| observations | Box(-10, 10, (9 + 9 (n-1) + 3 k + 2,), float32), see ``scene.observations`` |
| state | Box(-10, 10), see ``scene.global_state`` |
| rewards | the paper's baseline reward per agent (``core.TrafficJamEnv.agent_rewards``) |
| infos | ``crashed``, ``arrived``, ``collision`` (any crash so far), ``wait``, ``stl_signals`` |

An agent that arrives or crashes is terminated and leaves ``agents`` in that step; at the step
limit the remaining agents are truncated.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .core import TrafficJamEnv
from .model import TrafficJamModel


class TrafficJamParallelEnv(ParallelEnv):
    metadata: ClassVar[dict] = {"name": "traffic_jam_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, n_agents: int = 3, render_mode: str | None = None, **config):
        self.core = TrafficJamEnv({**config, "n_agents": n_agents}, render_mode=render_mode)
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.metadata = {**self.metadata, "render_fps": self.core.config["policy_frequency"]}
        self.state_space = spaces.Box(-10.0, 10.0, self.core.state().shape, dtype=np.float32)
        self._observation_spaces = dict(zip(self.possible_agents, self.core.observation_space, strict=True))
        self._action_spaces = dict(zip(self.possible_agents, self.core.action_space, strict=True))

    @property
    def horizon(self) -> int:
        """Env steps of a whole episode (``duration``; :func:`stlmarl.metrics.episode_horizon`)."""
        return int(self.core.config["duration"])

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]  # the same object every call, as PettingZoo requires

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.core.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._per_agent(obs), self._infos(info, self.agents)

    def step(self, actions: dict[str, int]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for agents not in the episode: {sorted(unknown)}; live: {self.agents}")
        joint = tuple(int(actions.get(agent, 0)) for agent in self.possible_agents)
        obs, _, _, truncated, info = self.core.step(joint)
        live = self.agents
        rewards = {a: info["agents_rewards"][self.agent_index[a]] for a in live}
        terminations = {a: info["agents_terminated"][self.agent_index[a]] for a in live}
        truncations = {a: bool(truncated and not terminations[a]) for a in live}
        observations = {a: o for a, o in self._per_agent(obs).items() if a in live}
        infos = self._infos(info, live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _per_agent(self, values) -> dict:
        return {agent: values[i] for i, agent in enumerate(self.possible_agents)}

    def _infos(self, info: dict, agents: list[str]) -> dict[str, dict]:
        out = {}
        signals = {name: value.tolist() for name, value in info["stl_signals"].items()}  # Python floats
        for agent in agents:
            i = self.agent_index[agent]
            out[agent] = {
                "crashed": info["crashed"][i],
                "arrived": info["arrived"][i],
                "collision": info["collision"],
                "wait": info["wait"][i],
                "stl_signals": {name: values[i] for name, values in signals.items()},
            }
        return out

    def state(self) -> np.ndarray:
        return self.core.state()

    def snapshot(self):
        """The scene as numpy arrays (:class:`envs.traffic_jam.scene.Snapshot`)."""
        return self.core.snapshot()

    def scenario_model(self) -> TrafficJamModel:
        """The shield's model of this env (:class:`envs.traffic_jam.model.TrafficJamModel`), for
        :class:`stlmarl.shield.Shield`; it predicts from :meth:`snapshot`."""
        return TrafficJamModel(self.core.config)

    def apply_control(self, index: int, control: np.ndarray) -> None:
        """Run agent ``index``'s next step with the constant (acceleration [m/s^2], steering [rad])
        ``control`` instead of its controllers' (a CBF-QP correction of the shield)."""
        self.core.control_overrides[index] = (float(control[0]), float(control[1]))

    def render(self):
        return self.core.render()

    def close(self) -> None:
        self.core.close()
