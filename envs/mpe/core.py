"""What Simple Coordination II and Simple Spread II share: a two-stage mpe2 scenario (its raw
env: :mod:`.raw`; their parallel envs, with the backend and the shield option: :mod:`.parallel`).

Each step the scenario computes every agent's quantities at once (:class:`Frame`, after mpe2's
physics: :meth:`StagedWorld.step` calls :meth:`TwoStageScenario.post_step`); ``reward``,
``observation`` and the infos read them. A scenario subclass says what "visiting" and
"covering" mean (:meth:`TwoStageScenario.stage_distances`) and lays out the observation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from mpe2._mpe_utils.core import Agent, Landmark, World
from mpe2._mpe_utils.scenario import BaseScenario

from stlmarl.stl.reward import COUNTERFACTUAL_KEY

from .model import nearest_agent_distance

AGENT_SIZE = 0.15  # mpe2's simple_spread agents; two touch below 0.3 between centres
LANDMARK_SIZE = 0.05
SPAWN_TRIES = 1000


@dataclass
class Frame:
    """The scenario's quantities at one step, per agent ``i`` (``[N]`` arrays; world units).

    ``first`` / ``second``: the distances that decide whether agent ``i``'s stage-1 landmark is
    visited and its stage-2 landmark covered (own landmark, or the nearest agent to landmark ``i``);
    ``visited_first``: that stage-1 distance was <= eps at some step so far; ``goal`` / ``other``:
    the current stage's distance and the other stage's; ``collisions``: other agents touching
    ``i`` now (mpe2's size rule); ``position``, ``velocity``: the agents' ``[N, 2]``."""

    position: np.ndarray
    velocity: np.ndarray
    first: np.ndarray
    second: np.ndarray
    visited_first: np.ndarray
    goal: np.ndarray
    other: np.ndarray
    collisions: np.ndarray
    gaps: np.ndarray  # [N, N]: the distances between the agents' centres
    observations: np.ndarray  # [N, obs_dim] float32
    #: the task signals had agent ``i`` not been there, ``[N removed, N rows]`` each (the spec's
    #: signal names; ``visited_first`` over the counterfactual episode), or None where the
    #: scenario has none (:meth:`TwoStageScenario.counterfactual_distances`;
    #: :class:`stlmarl.stl.reward.DifferenceCredit`)
    counterfactual: dict[str, np.ndarray] | None = None
    #: the scenario's own per-agent signals, ``[N]`` each (:meth:`TwoStageScenario.agent_signals`)
    agent_signals: dict[str, np.ndarray] = field(default_factory=dict)


class StageMemory(NamedTuple):
    """What a scenario remembers of an episode so far, per agent (leading env axes allowed):
    ``visited_first`` ``[..., N]`` (its stage-1 distance was <= eps at some step), ``collided``
    ``[..., N]`` (touched another agent at some step), ``visited_without`` ``[..., N removed, N
    rows]`` (row k's stage-1 landmark visited by an agent other than the removed one)."""

    visited_first: np.ndarray
    collided: np.ndarray
    visited_without: np.ndarray


class StagedWorld(World):
    """mpe2's world plus the scenario's stage memory, updated after the physics of every step."""

    def __init__(self, scenario: TwoStageScenario) -> None:
        super().__init__()
        self.scenario = scenario
        self.first_landmarks: list[Landmark] = []
        self.second_landmarks: list[Landmark] = []
        self.visited_first = np.zeros(0, dtype=bool)
        self.collided = np.zeros(0, dtype=bool)  # touched another agent at some step so far
        #: [N removed, N rows]: row k's stage-1 landmark visited so far by an agent other than the removed one
        self.visited_without = np.zeros((0, 0), dtype=bool)
        self.frame: Frame | None = None
        #: a reset places the entities only, without the frame and the infos: a batch computes
        #: those for several envs at once (:meth:`envs.mpe.batched.MPEBatch.reset`)
        self.place_only = False

    def step(self) -> None:
        super().step()
        self.scenario.post_step(self)

    def apply_environment_force(self, p_force: list) -> list:
        """mpe2's contact forces, over the pairs of colliding entities only (landmarks do not
        collide: mpe2's loop skips them too, after a call per pair)."""
        colliders = [k for k, entity in enumerate(self.entities) if entity.collide]
        entities = self.entities
        for n, a in enumerate(colliders):
            for b in colliders[n + 1 :]:
                f_a, f_b = self.get_collision_force(entities[a], entities[b])
                if f_a is not None:
                    p_force[a] = f_a + (0.0 if p_force[a] is None else p_force[a])
                if f_b is not None:
                    p_force[b] = f_b + (0.0 if p_force[b] is None else p_force[b])
        return p_force

    def positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Agents' positions and velocities, stage-1 and stage-2 landmarks' positions, ``[N, 2]``."""
        return (
            np.array([a.state.p_pos for a in self.agents]),
            np.array([a.state.p_vel for a in self.agents]),
            np.array([lm.state.p_pos for lm in self.first_landmarks]),
            np.array([lm.state.p_pos for lm in self.second_landmarks]),
        )


class TwoStageScenario(BaseScenario):
    """N agents, N stage-1 and N stage-2 landmarks; the paper's baseline reward (its "MPE
    Testbed"): ``global_reward = -c1 sum_i goal_i + c2 sum_i other_i`` and ``reward(agent) =
    -collision_penalty x`` (others touching it), mixed by the env's ``local_ratio`` as mpe2
    mixes them. ``c2`` and the penalty are arguments; the paper prints neither value of c.
    ``eps_first`` / ``eps_second`` (the "visited" and "covered" radii) and ``spacing`` (the least
    distance between agents at spawn, and between a stage's landmarks) are the spec's ``eps_1``,
    ``eps_2`` and ``D_safe``: :class:`TwoStageEnv` reads them from its spec file."""

    #: the spec's names of the stage-1 and stage-2 distance signals
    SIGNALS: tuple[str, str] = ("", "")
    COLORS = np.array([[0.85, 0.35, 0.35], [0.35, 0.75, 0.35], [0.35, 0.35, 0.85], [0.8, 0.65, 0.2], [0.6, 0.3, 0.8]])

    def __init__(
        self,
        *,
        c1: float = 1.0,
        c2: float = 0.1,
        collision_penalty: float = 1.0,
        eps_first: float = 0.1,
        eps_second: float = 0.1,
        spacing: float = 0.3,
    ) -> None:
        self.c1, self.c2, self.collision_penalty = float(c1), float(c2), float(collision_penalty)
        self.eps_first, self.eps_second, self.spacing = float(eps_first), float(eps_second), float(spacing)

    def make_world(self, N: int = 3) -> StagedWorld:  # noqa: N803 (mpe2's argument name)
        if N < 1:
            raise ValueError(f"N: the number of agents must be at least 1, got {N}")
        world = StagedWorld(self)
        world.dim_c = 2
        world.collaborative = True
        world.agents = [Agent() for _ in range(N)]
        for i, agent in enumerate(world.agents):
            agent.name = f"agent_{i}"
            agent.collide = True
            agent.silent = True
            agent.size = AGENT_SIZE
        world.first_landmarks = [Landmark() for _ in range(N)]
        world.second_landmarks = [Landmark() for _ in range(N)]
        for stage, landmarks in (("first", world.first_landmarks), ("second", world.second_landmarks)):
            for i, landmark in enumerate(landmarks):
                landmark.name = f"{stage} {i}"
                landmark.collide = False
                landmark.movable = False
                landmark.size = LANDMARK_SIZE
        world.landmarks = world.first_landmarks + world.second_landmarks
        return world

    def colors(self, world: StagedWorld) -> None:
        """Agents and landmarks drawn in the scenario's colours (first stage light, second dark)."""
        for agent in world.agents:
            agent.color = np.array([0.35, 0.35, 0.85])
        for lm in world.first_landmarks:
            lm.color = np.array([0.7, 0.7, 0.7])
        for lm in world.second_landmarks:
            lm.color = np.array([0.25, 0.25, 0.25])

    def reset_world(self, world: StagedWorld, np_random: np.random.Generator) -> None:
        """Agents at rest, uniform in [-1, 1]^2, at least ``spacing`` apart; each stage's
        landmarks uniform in [-1, 1]^2, at least ``spacing`` apart (so the agents can cover them
        all at once).
        Every draw comes from ``np_random``."""
        self.colors(world)
        for group in (world.agents, world.first_landmarks, world.second_landmarks):
            for entity, position in zip(group, _spaced_points(np_random, len(group), self.spacing), strict=True):
                entity.state.p_pos = position
                entity.state.p_vel = np.zeros(world.dim_p)
        for agent in world.agents:
            agent.state.c = np.zeros(world.dim_c)
        n = len(world.agents)
        world.visited_first = np.zeros(n, dtype=bool)
        world.collided = np.zeros(n, dtype=bool)
        world.visited_without = np.zeros((n, n), dtype=bool)
        if not world.place_only:
            self.refresh(world)

    def post_step(self, world: StagedWorld) -> None:
        self.refresh(world)

    def stage_distances(self, position: np.ndarray, first: np.ndarray, second: np.ndarray):
        """``(first, second)`` ``[N]``: what agent ``i``'s stage-1 visit and stage-2 cover are
        measured by (scenario-specific)."""
        raise NotImplementedError

    def counterfactual_distances(
        self, position: np.ndarray, first: np.ndarray, second: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``(first, second)`` ``[N removed, N rows]``: :meth:`stage_distances` with agent ``i``
        removed from the scene, for difference rewards; None (the default) where removing an
        agent leaves nothing to measure (a scenario whose rows are the agents' own landmarks)."""
        return None

    def agent_signals(self, frame: Frame, first: np.ndarray, second: np.ndarray) -> dict[str, np.ndarray]:
        """More STL signals, ``[N]`` each, from the frame and the landmarks' positions ``[N, 2]``
        (scenario-specific; none by default)."""
        return {}

    def counterfactual_agent_signals(self, signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """:meth:`agent_signals` had agent ``i`` not been there, ``[N removed, N rows]`` each
        (scenario-specific; needed when :meth:`counterfactual_distances` is not None)."""
        return {}

    def observations(self, frame: Frame, parts: tuple[np.ndarray, ...]) -> np.ndarray:
        """``[..., N, obs_dim]`` from the frame and ``parts`` (positions, velocities, stage-1 and
        stage-2 landmarks, ``[..., N, 2]`` each) (scenario-specific)."""
        raise NotImplementedError

    def refresh(self, world: StagedWorld) -> Frame:
        """Recompute ``world.frame`` from the entities' states and update the stage memory
        (call it after moving entities by hand)."""
        sizes = np.array([a.size for a in world.agents])
        memory = StageMemory(world.visited_first, world.collided, world.visited_without)
        frame, memory = self.compute_frame(world.positions(), sizes, memory)
        world.visited_first, world.collided, world.visited_without = memory
        world.frame = frame
        return frame

    def compute_frame(
        self, parts: tuple[np.ndarray, ...], sizes: np.ndarray, memory: StageMemory
    ) -> tuple[Frame, StageMemory]:
        """The frame of the scenes ``parts`` (agents' positions and velocities, stage-1 and
        stage-2 landmarks, ``[..., N, 2]`` each: one env, or a batch of envs along leading axes;
        ``sizes`` ``[N]``) after ``memory`` (the stage memory before them), and the memory after.
        One definition for one env (:meth:`refresh`) and for a batch (:mod:`.batched`)."""
        position, velocity, first_pos, second_pos = parts
        n = position.shape[-2]
        first, second = self.stage_distances(position, first_pos, second_pos)
        visited = memory.visited_first | (first <= self.eps_first)
        gaps = np.linalg.norm(position[..., :, None, :] - position[..., None, :, :], axis=-1)
        touching = (gaps < sizes[:, None] + sizes[None, :]) & ~np.eye(n, dtype=bool)
        collisions = touching.sum(axis=-1)
        frame = Frame(
            position=position,
            velocity=velocity,
            first=first,
            second=second,
            visited_first=visited.copy(),
            goal=np.where(visited, second, first),
            other=np.where(visited, first, second),
            collisions=collisions,
            gaps=gaps,
            observations=np.zeros(0),
        )
        frame.observations = self.observations(frame, parts).astype(np.float32)
        frame.agent_signals = self.agent_signals(frame, first_pos, second_pos)
        visited_without = memory.visited_without
        without = self.counterfactual_distances(position, first_pos, second_pos)
        if without is not None:
            first_without, second_without = without
            visited_without = visited_without | (first_without <= self.eps_first)
            names = self.SIGNALS
            frame.counterfactual = {
                names[0]: first_without,
                names[1]: second_without,
                "visited_first": visited_without.astype(float),
                **self.counterfactual_agent_signals(frame.agent_signals),
            }
        return frame, StageMemory(visited, memory.collided | (collisions > 0), visited_without)

    def own_rewards(self, frame: Frame) -> np.ndarray:
        """``[..., N]``: each agent's own reward, ``-collision_penalty`` per agent touching it."""
        return -self.collision_penalty * frame.collisions.astype(float)

    def team_reward(self, frame: Frame) -> np.ndarray:
        """``[...]``: the team's ``-c1 sum_i goal_i + c2 sum_i other_i``."""
        return -self.c1 * frame.goal.sum(axis=-1) + self.c2 * frame.other.sum(axis=-1)

    def rewards(self, frame: Frame, local_ratio: float | None) -> np.ndarray:
        """``[..., N]``: every agent's reward, the team's mixed with its own by ``local_ratio`` as
        mpe2 mixes :meth:`global_reward` and :meth:`reward` (its own alone for None)."""
        own = self.own_rewards(frame)
        if local_ratio is None:
            return own
        return self.team_reward(frame)[..., None] * (1 - local_ratio) + own * local_ratio

    def reward(self, agent: Agent, world: StagedWorld) -> float:
        return float(self.own_rewards(world.frame)[_index(agent)])

    def global_reward(self, world: StagedWorld) -> float:
        return float(self.team_reward(world.frame))

    def observation(self, agent: Agent, world: StagedWorld) -> np.ndarray:
        return world.frame.observations[_index(agent)]

    def infos(self, world: StagedWorld, signals: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
        """Per agent: ``stl_signals`` (Python floats), ``collision`` (touching another now),
        ``crashed`` (touched another at some step so far: what the episode's safety counts),
        ``visited_first``, ``covered_second`` (covered now, having visited the first); and
        with difference credit ``stl_counterfactual``. ``signals``: ``[N]`` each."""
        frame = world.frame
        counterfactual = frame.counterfactual
        return self.batch_infos(
            [agent.name for agent in world.agents],
            second=frame.second[None],
            visited_first=frame.visited_first[None],
            collisions=frame.collisions[None],
            collided=world.collided[None],
            signals={name: v[None] for name, v in signals.items()},
            counterfactual=None if counterfactual is None else {k: v[None] for k, v in counterfactual.items()},
        )[0]

    def batch_infos(
        self,
        agents: list[str],
        *,
        second: np.ndarray,
        visited_first: np.ndarray,
        collisions: np.ndarray,
        collided: np.ndarray,
        signals: dict[str, np.ndarray],
        counterfactual: dict[str, np.ndarray] | None,
    ) -> list[dict[str, dict[str, Any]]]:
        """:meth:`infos` of a batch of envs, one dict per env: the frame's ``second``,
        ``visited_first`` and ``collisions``, ``collided`` and ``signals`` ``[E, N]`` each,
        ``counterfactual`` ``[E, N, N]`` each."""
        flags = np.stack(
            [collisions > 0, collided.astype(bool), visited_first, (second <= self.eps_second) & visited_first], axis=-1
        ).tolist()  # [E][N][4]
        names = list(signals)
        values = np.stack([signals[name] for name in names], axis=-1).tolist()  # [E][N][signals]
        if counterfactual is not None:
            counter_names = list(counterfactual)
            counter_rows = np.stack([counterfactual[name] for name in counter_names], axis=-2).tolist()  # [E][N][k][N]
        out = []
        for e, (env_flags, env_values) in enumerate(zip(flags, values, strict=True)):
            infos = {}
            for i, agent in enumerate(agents):
                collision, crashed, visited, covered = env_flags[i]
                info = {
                    "stl_signals": dict(zip(names, env_values[i], strict=True)),
                    "collision": collision,
                    "crashed": crashed,
                    "visited_first": visited,
                    "covered_second": covered,
                }
                if counterfactual is not None:
                    info[COUNTERFACTUAL_KEY] = dict(zip(counter_names, counter_rows[e][i], strict=True))
                infos[agent] = info
            out.append(infos)
        return out


def frame_signals(
    scenario: TwoStageScenario, gap_signal: str, frame: Frame, backup_gaps: np.ndarray
) -> dict[str, np.ndarray]:
    """The spec's signals of a frame, ``[..., N]`` each (one env, or a batch along leading axes):
    the scenario's stage-1 and stage-2 distances, ``visited_first`` (0/1), the shield's backup's
    gap ``gap_signal`` (``brake_gap`` or ``coast_gap``: the least of ``backup_gaps`` ``[..., N,
    N]``, :meth:`MPEModel.scene`), ``dist_nearest_agent`` (:mod:`.model`) and the scenario's
    :meth:`~TwoStageScenario.agent_signals`."""
    first, second = scenario.SIGNALS
    return {
        first: frame.first,
        second: frame.second,
        "visited_first": frame.visited_first.astype(float),
        gap_signal: backup_gaps.min(axis=-1),
        "dist_nearest_agent": nearest_agent_distance(frame.position),
        **frame.agent_signals,
    }


def current_goals(first: np.ndarray, second: np.ndarray, visited_first: np.ndarray) -> np.ndarray:
    """``[..., N, 2]``: each landmark pair's current goal, stage-1 landmark ``i`` until it has been
    visited, then stage-2 landmark ``i`` (world positions; the goal the baseline reward measures)."""
    return np.where(visited_first[..., None], second, first)


def others_relative(position: np.ndarray) -> np.ndarray:
    """``[..., N, 2 (N - 1)]``: each agent's view of the other agents' positions, relative to its
    own, in agent order (mpe2's ``other_pos``)."""
    n = position.shape[-2]
    relative = position[..., None, :, :] - position[..., :, None, :]  # [..., agent, other, 2]
    return relative[..., ~np.eye(n, dtype=bool), :].reshape(*position.shape[:-2], n, 2 * (n - 1))


def _index(agent: Agent) -> int:
    return int(agent.name.rsplit("_", 1)[1])


def _spaced_points(np_random: np.random.Generator, count: int, spacing: float) -> list[np.ndarray]:
    """``count`` points uniform in [-1, 1]^2, each at least ``spacing`` from the ones before."""
    points: list[np.ndarray] = []
    for _ in range(count):
        for _ in range(SPAWN_TRIES):
            candidate = np_random.uniform(-1, +1, 2)
            if all(np.linalg.norm(candidate - p) >= spacing for p in points):
                points.append(candidate)
                break
        else:
            raise ValueError(f"cannot place {count} points {spacing} apart in [-1, 1]^2")
    return points
