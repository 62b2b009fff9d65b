"""A scenario env with the STL safety shield, in PettingZoo's action-mask convention.

The env is a PettingZoo ``ParallelEnv`` with ``snapshot()`` and ``scenario_model()``
(:mod:`envs.scenarios`); for CBF-QP corrections also ``apply_control(i, control)``, which runs
agent ``i``'s next step with that low-level control (Traffic-jam has it; the MPE envs do not).

Each observation becomes ``{"observation": <the env's>, "action_mask": int8[n_actions]}``, 1 for
the actions the shield certifies (:mod:`stlmarl.shield`), so that any policy can sample only
allowed actions. An action that is sent although masked is replaced by the agent's safest
allowed action (the shield guarantees safety whatever the policy does); infos say so. With
``correction`` on, an action allowed thanks to a CBF-QP correction is executed with the
corrected low-level control. Every info gets ``shield``: this agent's ``removed`` actions,
``fallback``, ``overridden``, ``corrected`` flags, and the step's ``min_barrier``.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from stlmarl.shield import Shield
from stlmarl.stl import Spec, load_spec


class ShieldedParallelEnv(ParallelEnv):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        env: ParallelEnv,
        spec: Spec | str | Path,
        *,
        correction: bool = False,
        gamma: float | None = None,
    ):
        if correction and not hasattr(env, "apply_control"):
            raise ValueError(f"shield correction: {type(env).__name__} cannot apply a corrected control")
        self.env = env
        spec = spec if isinstance(spec, Spec) else load_spec(spec)
        self.shield = Shield(spec, env.scenario_model(), correction=correction, gamma=gamma)
        self.possible_agents = list(env.possible_agents)
        self.agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.render_mode = env.render_mode
        self.metadata = {
            **self.metadata,
            "name": f"{env.metadata['name']}_shielded",
            "render_fps": env.metadata["render_fps"],
        }
        self.state_space = env.state_space
        n_actions = self.shield.model.n_actions
        self._observation_spaces = {
            a: spaces.Dict(
                {
                    "observation": env.observation_space(a),
                    "action_mask": spaces.Box(0, 1, (n_actions,), dtype=np.int8),
                }
            )
            for a in self.possible_agents
        }
        self._mask = np.ones((len(self.possible_agents), n_actions), dtype=bool)

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.env.action_space(agent)

    def _update_mask(self) -> None:
        self._mask = self.shield.mask(self.env.snapshot())

    def _wrap(self, observations: dict) -> dict:
        index = self.agent_index
        return {
            a: {"observation": o, "action_mask": self._mask[index[a]].astype(np.int8)} for a, o in observations.items()
        }

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        self._update_mask()
        return self._wrap(observations), infos

    def step(self, actions: dict[str, int]):
        index = self.agent_index
        mask, removed = self._mask, (~self._mask).sum(axis=1)
        executed, overridden, corrected = {}, {}, {}
        for agent, action in actions.items():
            i, a = index[agent], int(action)
            overridden[agent] = not mask[i, a]
            if overridden[agent]:  # never execute a masked action: the safest allowed instead
                allowed = np.flatnonzero(mask[i])
                a = int(allowed[np.argmax(self.shield.safety[i, allowed])])
            executed[agent] = a
            control = self.shield.corrections[i, a]
            corrected[agent] = bool(np.isfinite(control).all())
            if corrected[agent]:
                self.env.apply_control(i, control)
        fell_back, min_barrier = self.shield.fell_back.copy(), self.shield.last.min_barrier
        observations, rewards, terminations, truncations, infos = self.env.step(executed)
        self.agents = list(self.env.agents)
        if self.agents:
            self._update_mask()
        for agent, info in infos.items():
            i = index[agent]
            info["shield"] = {
                "removed": int(removed[i]),
                "fallback": bool(fell_back[i]),
                "overridden": overridden.get(agent, False),
                "corrected": corrected.get(agent, False),
                "min_barrier": min_barrier,
            }
        return self._wrap(observations), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.env.state()

    def snapshot(self):
        return self.env.snapshot()

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()
