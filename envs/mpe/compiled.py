"""The compiled twin of mpe2's step for the two-stage scenarios (``backend="compiled"``, the
default; ``backend="mpe2"``: PettingZoo's AEC-to-parallel conversion over mpe2's ``SimpleEnv``,
the reference and the renderer).

mpe2 steps a parallel env as N agent turns of its AEC env: every turn goes through PettingZoo's
wrappers and bookkeeping, and the world step loops over entity objects. That Python, not the
physics, is most of an MPE step. :class:`CompiledParallelEnv` steps the same raw env
(:class:`~envs.mpe.raw.TwoStageEnv`: its world, scenario, seeds, spaces and infos) in one call:

1. the actions become mpe2's control forces (``_set_action``: a unit push along -x, +x, -y or +y
   times the sensitivity 5);
2. :func:`~.physics.world_step` (numba) does mpe2's ``World.step`` on ``[N, 2]`` arrays: the soft contact
   force of every pair of agents (``contact_force * delta / dist * k * logaddexp(0, -(dist -
   dist_min) / k)``, summed in mpe2's pair order), then position ``+= v dt`` and velocity
   ``v (1 - damping) + F / m dt``; the results are written back into the entities;
3. the scenario refreshes its frame, and rewards, truncation, observations, ``state()`` and
   infos are mpe2's (the team reward mixed with each agent's by ``local_ratio``; truncated after
   ``max_cycles`` steps).

Positions and velocities agree with mpe2's to 1e-9 (numba's ``exp`` and ``log1p`` may differ
from numpy's in the last bit), and the rest follows (``tests/envs/test_mpe_compiled.py`` runs
both in lockstep over seeded episodes). Agents with a speed limit, control noise, their own
acceleration or unequal masses (none in these scenarios) are refused.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from .physics import PUSH, SENSITIVITY, world_step
from .raw import TwoStageEnv


class CompiledParallelEnv(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over a :class:`TwoStageEnv`, stepped without its AEC turns
    (see the module doc); the same API, spaces, seeds and episodes as mpe2's parallel env."""

    def __init__(self, raw: TwoStageEnv):
        self.raw = raw
        self.metadata = raw.metadata
        self.render_mode = raw.render_mode
        self.possible_agents = list(raw.possible_agents)
        self.agents: list[str] = []
        self.state_space = raw.state_space
        world = raw.world
        agents = world.agents
        refused = [
            name
            for name, bad in (
                ("a speed limit", any(a.max_speed is not None for a in agents)),
                ("control noise", any(a.u_noise for a in agents)),
                ("an acceleration of its own", any(a.accel is not None for a in agents)),
                ("unequal masses", len({a.mass for a in agents}) > 1),
                ("an agent that does not move or collide", not all(a.movable and a.collide for a in agents)),
                ("a landmark that collides or moves", any(lm.collide or lm.movable for lm in world.landmarks)),
                ("communication", not all(a.silent for a in agents)),
            )
            if bad
        ]
        if refused:
            raise ValueError(
                f"backend='compiled' steps the two-stage scenarios' worlds; this one has {', '.join(refused)}"
            )
        self._sizes = np.array([a.size for a in agents], dtype=np.float64)
        self._physics = (float(agents[0].mass), world.dt, world.damping, world.contact_force, world.contact_margin)
        self._silent = np.zeros(world.dim_c)

    @staticmethod
    def batched(envs: list[CompiledParallelEnv]):
        """``envs`` stepped as one batch (:class:`envs.mpe.batched.MPEBatch`)."""
        from .batched import MPEBatch

        return MPEBatch(envs)

    @property
    def unwrapped(self) -> TwoStageEnv:
        """The raw mpe2 env (its world, scenario and renderer), as mpe2's parallel env answers."""
        return self.raw

    def observation_space(self, agent: str):
        return self.raw.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.raw.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.raw.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        observations = self.raw.world.frame.observations
        return {a: observations[i].copy() for i, a in enumerate(self.agents)}, dict(self.raw.infos)

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        raw, world = self.raw, self.raw.world
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"no action for {missing}")
        chosen = np.array([int(actions[a]) for a in self.possible_agents])
        if ((chosen < 0) | (chosen >= len(PUSH))).any():
            given = dict(zip(self.possible_agents, chosen.tolist(), strict=True))
            raise ValueError(f"actions must be in [0, {len(PUSH)}), got {given}")
        control = PUSH[chosen] * SENSITIVITY
        position, velocity, _, _ = world.positions()
        world_step(position[None], velocity[None], control[None], self._sizes, *self._physics)
        for i, agent in enumerate(world.agents):
            agent.action.u, agent.action.c = control[i], self._silent
            agent.state.p_pos, agent.state.p_vel = position[i], velocity[i]
            agent.state.c = np.zeros(world.dim_c)
        raw.scenario.post_step(world)
        rewards = dict(
            zip(self.possible_agents, raw.scenario.rewards(world.frame, raw.local_ratio).tolist(), strict=True)
        )
        raw.steps += 1
        terminal = bool(raw.scenario.is_terminal(world))
        truncated = not terminal and raw.steps >= raw.max_cycles
        raw._write_infos()
        observations = world.frame.observations
        live = self.agents
        out = {a: observations[i].copy() for i, a in enumerate(self.possible_agents) if a in live}
        terminations = dict.fromkeys(live, terminal)
        truncations = dict.fromkeys(live, truncated)
        infos = {a: raw.infos[a] for a in live}
        if terminal or truncated:
            self.agents = []
        return out, {a: rewards[a] for a in live}, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """mpe2's ``state()``: every agent's observation, concatenated (float32)."""
        return self.raw.world.frame.observations.reshape(-1).astype(np.float32)

    def snapshot(self):
        return self.raw.snapshot()

    def scenario_model(self):
        return self.raw.scenario_model()

    def render(self):
        return self.raw.render()

    def close(self) -> None:
        self.raw.close()
