"""Several compiled two-stage envs stepped as one array program (EnvPool's habit): the batched
sampler's MPE core (:class:`stlmarl.rllib.batched_runner.BatchedEnvRunner`).

:class:`MPEBatch` holds the scenes of ``E`` :class:`~envs.mpe.compiled.CompiledParallelEnv` of
one configuration (scenario, N, physics, rewards, spec) as ``[E, N, 2]`` arrays and steps them
all in one call, as each env's own ``step`` would:

1. mpe2's physics for every env in one compiled call (:func:`~.physics.world_step`, the compiled
   backend's, over a leading env axis);
2. the frame of every env at once (:meth:`~envs.mpe.core.TwoStageScenario.compute_frame`: the
   one definition of the scenario's distances, stage memory, observations and signals, here on
   ``[E, ...]`` arrays), the rewards (:meth:`~envs.mpe.core.TwoStageScenario.rewards`), the
   truncation after ``max_cycles`` steps;
3. every env's backup scene for the shield in one compiled call
   (:meth:`~envs.mpe.model.MPEModel.scene`), the STL signals
   (:func:`~envs.mpe.core.frame_signals`) and the infos
   (:meth:`~envs.mpe.core.TwoStageScenario.batch_infos`).

Between resets the batch owns the episodes: an env's own world (its entities, frame and stage
memory) keeps the state it had at its reset until :meth:`MPEBatch.sync` writes the batch's back
(rendering, or anyone reading the world). New episodes: :meth:`MPEBatch.reset` starts them in
several envs together (each env's own unseeded spawn, then their frames at once), or an env's own
seeded reset followed by :meth:`MPEBatch.load`. The two-stage scenarios end episodes only by
truncation, all agents at once. ``tests/envs/test_mpe_batched.py`` steps a batch and the same
envs one by one from the same seeds and actions: equal observations, rewards, infos and scenes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from mpe2._mpe_utils.scenario import BaseScenario

from .core import StageMemory, frame_signals
from .model import Snapshot
from .physics import PUSH, SENSITIVITY, world_step

if TYPE_CHECKING:
    from .compiled import CompiledParallelEnv


@dataclass
class BatchStep:
    """One step of every env of a batch: ``observations`` ``[E, N, obs_dim]`` and ``state``
    ``[E, N * obs_dim]`` (float32, mpe2's ``state()``), ``rewards`` ``[E, N]``, ``truncated``
    ``[E]`` (after ``max_cycles`` steps; the two-stage scenarios never terminate), ``infos`` (per
    env, per agent, as the env's own)."""

    observations: np.ndarray
    state: np.ndarray
    rewards: np.ndarray
    truncated: np.ndarray
    infos: list[dict[str, dict[str, Any]]]


class MPEBatch:
    """``envs``' scenes as one batch (see the module doc). Every env must have been reset."""

    def __init__(self, envs: list[CompiledParallelEnv]):
        if not envs:
            raise ValueError("MPEBatch: no envs")
        first = envs[0]
        key = _configuration(first)
        odd = [k for k, env in enumerate(envs) if _configuration(env) != key]
        if odd:
            raise ValueError(f"MPEBatch: envs {odd} differ from env 0 in scenario, N, physics, rewards or spec")
        if type(first.raw.scenario).is_terminal is not BaseScenario.is_terminal:
            raise ValueError("MPEBatch: the scenario ends episodes early (is_terminal); step its envs one by one")
        self.envs = list(envs)
        raw = first.raw
        self.agents = list(first.possible_agents)
        self.scenario, self.model = raw.scenario, raw.scenario_model()
        self.local_ratio, self.max_cycles = raw.local_ratio, raw.max_cycles
        self._sizes, self._physics = first._sizes, first._physics
        n, e = len(self.agents), len(envs)
        self.position, self.velocity = np.zeros((e, n, 2)), np.zeros((e, n, 2))
        self.first, self.second = np.zeros((e, n, 2)), np.zeros((e, n, 2))
        self.memory = StageMemory(np.zeros((e, n), bool), np.zeros((e, n), bool), np.zeros((e, n, n), bool))
        self.steps = np.zeros(e, dtype=np.int64)
        #: the shield's view of every env's scene, with a leading env axis (:meth:`snapshot`)
        self.scene = Snapshot(np.zeros((e, n, 2)), np.zeros((e, n, 2)), np.zeros((e, n, n, 2)), np.zeros((e, n, n)))
        self._stale = np.zeros(e, dtype=bool)  # envs whose own world lags the batch (:meth:`sync`)
        for index in range(e):
            self.load(index)

    def __len__(self) -> int:
        return len(self.envs)

    def load(self, index: int) -> None:
        """Copy env ``index``'s scene (after its reset) into the batch."""
        raw = self.envs[index].raw
        world = raw.world
        self._place(index)
        for field, value in zip(self.memory, (world.visited_first, world.collided, world.visited_without), strict=True):
            field[index] = value
        self.steps[index] = raw.steps
        self._write_scenes(index, raw.snapshot())
        self._stale[index] = False

    def _place(self, index: int) -> None:
        """Env ``index``'s entities (agents' positions and velocities, landmarks) into the batch."""
        world = self.envs[index].raw.world
        self.position[index], self.velocity[index], self.first[index], self.second[index] = world.positions()

    def _write_scenes(self, rows, snap: Snapshot) -> None:
        """``snap`` (one env's scene, or several along a leading axis) into :attr:`scene` at ``rows``."""
        for field in fields(Snapshot):
            getattr(self.scene, field.name)[rows] = getattr(snap, field.name)

    def snapshot(self, index: int) -> Snapshot:
        """Env ``index``'s scene for the shield (its env's ``snapshot()``; views of :attr:`scene`)."""
        return self._scenes_at(index)

    def stacked(self, indices: list[int]) -> Snapshot:
        """The scenes of envs ``indices`` with a leading env axis (``MPEModel.stack`` of their snapshots)."""
        return self._scenes_at(np.asarray(indices))

    def _scenes_at(self, rows) -> Snapshot:
        """:attr:`scene` at ``rows`` (an env index, or an index array: a leading env axis)."""
        return Snapshot(*(getattr(self.scene, field.name)[rows] for field in fields(Snapshot)))

    def reset(self, indices: list[int]) -> tuple[np.ndarray, list[dict[str, dict[str, Any]]]]:
        """Start new episodes in envs ``indices`` (unseeded: each env's generator goes on), as
        each env's own ``reset`` would, their frames computed together: the observations
        ``[k, N, obs_dim]`` and the infos, per env of ``indices``."""
        rows = np.asarray(indices, dtype=np.int64)
        for index in indices:
            env = self.envs[index]
            world = env.raw.world
            world.place_only = True
            try:
                env.raw.reset()
            finally:
                world.place_only = False
            env.agents = list(env.possible_agents)
            self._place(index)
        for field in self.memory:
            field[rows] = False
        self.steps[rows] = 0
        self._stale[rows] = True
        frame, memory = self.scenario.compute_frame(
            (self.position[rows], self.velocity[rows], self.first[rows], self.second[rows]),
            self._sizes,
            StageMemory(*(field[rows] for field in self.memory)),
        )
        for field, value in zip(self.memory, memory, strict=True):
            field[rows] = value
        gaps, scenes = self.model.scene(frame.position, frame.velocity)
        self._write_scenes(rows, scenes)
        return frame.observations, self._infos(frame, memory, gaps)

    def _infos(self, frame, memory: StageMemory, backup_gaps: np.ndarray) -> list[dict[str, dict[str, Any]]]:
        """The infos of ``frame``'s envs (the stage memory after it, the backups' gaps)."""
        return self.scenario.batch_infos(
            self.agents,
            second=frame.second,
            visited_first=frame.visited_first,
            collisions=frame.collisions,
            collided=memory.collided,
            signals=frame_signals(self.scenario, self.model.gap_signal, frame, backup_gaps),
            counterfactual=frame.counterfactual,
        )

    def step(self, actions: np.ndarray) -> BatchStep:
        """Every env one step: ``actions`` ``[E, N]`` (mpe2's discrete actions, agent order)."""
        actions = np.asarray(actions)
        if actions.shape != self.position.shape[:2]:
            raise ValueError(
                f"actions must be [envs, agents] = {list(self.position.shape[:2])}, got {list(actions.shape)}"
            )
        if ((actions < 0) | (actions >= len(PUSH))).any():
            raise ValueError(f"actions must be in [0, {len(PUSH)}), got {actions.tolist()}")
        live = self.steps < self.max_cycles
        if not live.all():
            raise RuntimeError(
                f"MPEBatch.step: the episodes of envs {np.flatnonzero(~live).tolist()} ended: reset them"
            )
        world_step(self.position, self.velocity, PUSH[actions] * SENSITIVITY, self._sizes, *self._physics)
        parts = (self.position.copy(), self.velocity.copy(), self.first, self.second)
        frame, self.memory = self.scenario.compute_frame(parts, self._sizes, self.memory)
        backup_gaps, self.scene = self.model.scene(parts[0], parts[1])
        infos = self._infos(frame, self.memory, backup_gaps)
        self.steps += 1
        self._stale[:] = True
        observations = frame.observations
        return BatchStep(
            observations=observations,
            state=observations.reshape(len(self), -1),
            rewards=self.scenario.rewards(frame, self.local_ratio),
            truncated=self.steps >= self.max_cycles,
            infos=infos,
        )

    def end(self, index: int) -> None:
        """Env ``index``'s episode ended in the batch: its own env says so (no agents left)."""
        self.envs[index].agents = []
        self.envs[index].raw.steps = int(self.steps[index])

    def sync(self, index: int) -> None:
        """Write the batch's scene of env ``index`` back into its own world (entities, stage
        memory, frame, infos), as if it had stepped itself."""
        if not self._stale[index]:
            return
        raw = self.envs[index].raw
        world = raw.world
        for i, agent in enumerate(world.agents):
            agent.state.p_pos, agent.state.p_vel = self.position[index, i].copy(), self.velocity[index, i].copy()
        world.visited_first, world.collided, world.visited_without = (field[index].copy() for field in self.memory)
        raw.scenario.refresh(world)
        raw.steps = int(self.steps[index])
        raw._write_infos()
        self._stale[index] = False


def _configuration(env: CompiledParallelEnv) -> tuple:
    """What envs of one batch must share: scenario class and constants, agents, physics, rewards,
    episode length and the shield model's backup."""
    raw = env.raw
    scenario = raw.scenario
    return (
        type(scenario),
        tuple(env.possible_agents),
        tuple(env._sizes.tolist()),
        env._physics,
        (scenario.c1, scenario.c2, scenario.collision_penalty, scenario.eps_first, scenario.eps_second),
        (raw.local_ratio, raw.max_cycles),
        raw.scenario_model().backup,
    )
