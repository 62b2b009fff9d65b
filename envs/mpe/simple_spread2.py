"""
# Simple Spread II

| | |
| --- | --- |
| Agents | `agent_0` .. `agent_{N-1}` (N = 3 by default) |
| Actions | Discrete(5): 0 stay, 1 left (-x), 2 right (+x), 3 down (-y), 4 up (+y) (mpe2's order) |
| Observation | Box(4 + 7N + 2(N-1)): `[self_vel, self_pos, first_rel, second_rel, visited, goal_rel, others_rel]` |
| State | all observations, concatenated (mpe2's `state()`) |
| Spec | `envs/specs/simple_spread2.yaml` |

N stage-1 and N stage-2 landmarks belong to no agent: together the agents must visit every
stage-1 landmark (some agent within 0.1 of it), then cover every stage-2 landmark, without
touching each other; who goes where they infer (the paper's "MPE Testbed"). Agent `i` answers
in the spec and the infos for landmark `i` of each stage: `visited_first` is 1 once stage-1
landmark `i` has been visited, `covered_second` when stage-2 landmark `i` is covered after that.
The observation holds every landmark's position relative to the agent, every landmark pair's
`visited_first` (`visited`), and `goal_rel`: each pair's current goal relative to the agent
(stage-1 landmark `k` until it is visited, then stage-2 landmark `k`; as in Simple Coordination
II), with the pairs ranked by the agent's distance to their current goal (nearest first, the same
order in `first_rel`, `second_rel`, `visited` and `goal_rel`), and `others_rel` ranked by
distance too. In landmark order, a policy has to find the nearest of N goals in N slots, and
trained on it MAPPO agents visited 35-43% of the stage-1 landmarks; ranked, with the agent rows
and difference rewards of the spec, 65-70% (docs/scenarios/mpe.md). Episodes last `max_cycles`
steps (25). Agents start at rest at least 0.3 apart; each stage's landmarks are at least 0.3
apart.

Reward (the paper's baseline): the team's `-c1 sum_i min_j |p_j - goal_i| + c2 sum_i min_j
|p_j - other_i|` (goal: stage-1 landmark `i` until visited, then stage-2 landmark `i`; other:
the one not the goal), mixed with each agent's `-collision_penalty` per agent touching it by
`local_ratio` as mpe2's simple_spread mixes them.

Infos per agent: `stl_signals` (`cover_first`, `cover_second`, `visited_first`, the shield
backup's gap `brake_gap` (`coast_gap` with the spec's `shield.backup: coast`),
`dist_nearest_agent`, and the agent's own `nearest_first`, `nearest_second`: its distance to the
nearest stage-1 landmark and to the nearest open stage-2 one, whose stage-1 partner is visited,
3 if none), `collision`, `crashed`, `visited_first`, `covered_second`, and (N >= 2)
`stl_counterfactual`: those task signals of every row `k` (lists of N) as they would be without
this agent (its own `nearest_*` row then 3: nobody there), for a spec with `credit: difference`
(`stlmarl.stl.reward.DifferenceCredit`).

### Arguments

``` python
simple_spread2.parallel_env(N=3, local_ratio=0.5, max_cycles=25, c1=1.0, c2=0.1,
                            collision_penalty=1.0, render_mode=None, backend="compiled", shield=False, spec=None)
```

As for Simple Coordination II (`envs.mpe.simple_coordination2`).
"""

from __future__ import annotations

import numpy as np
from mpe2._mpe_utils.simple_env import make_env

from .core import (
    Frame,
    TwoStageScenario,
    current_goals,
)
from .parallel import parallel_wrapper_fn
from .raw import TwoStageEnv

#: world units: ``nearest_second`` while no stage-2 landmark is open, and an agent's own signals
#: with it removed (more than the arena's diagonal, 2.83; distances beyond are capped at it)
FAR = 3.0


class Scenario(TwoStageScenario):
    SIGNALS = ("cover_first", "cover_second")

    def stage_distances(self, position: np.ndarray, first: np.ndarray, second: np.ndarray):
        """Landmark ``i``'s distance to the nearest agent, per stage. Keeps the agent-landmark
        distances ``[..., agent, landmark]`` for the frame's other quantities (the same
        :meth:`~envs.mpe.core.TwoStageScenario.compute_frame` call)."""
        landmarks = np.concatenate([first, second], axis=-2)  # [..., 2N, 2]
        self._to = np.sqrt(((position[..., :, None, :] - landmarks[..., None, :, :]) ** 2).sum(axis=-1))
        nearest = self._to.min(axis=-2)
        n = first.shape[-2]
        return nearest[..., :n], nearest[..., n:]

    def counterfactual_distances(self, position: np.ndarray, first: np.ndarray, second: np.ndarray):
        """Landmark ``k``'s distance to the nearest agent other than ``i``, ``[..., i, k]`` per
        stage (None for one agent: removing it leaves no team): the nearest agent's removal
        leaves the second nearest, anyone else's the nearest."""
        n = position.shape[-2]
        if n < 2:
            return None
        two = np.partition(self._to, 1, axis=-2)  # [..., agent, 2N]: rows 0, 1 the nearest, second nearest
        nearest_is = self._to.argmin(axis=-2)[..., None, :] == np.arange(n)[:, None]  # [..., removed, 2N]
        without = np.where(nearest_is, two[..., 1:2, :], two[..., 0:1, :])
        return without[..., :n], without[..., n:]

    def agent_signals(self, frame: Frame, first: np.ndarray, second: np.ndarray) -> dict[str, np.ndarray]:
        """Agent ``i``'s distance to its nearest stage-1 landmark, and to its nearest open
        stage-2 landmark (one whose stage-1 partner has been visited; ``FAR`` if none), capped at
        ``FAR``."""
        n = first.shape[-2]
        open_second = np.where(frame.visited_first[..., None, :], self._to[..., n:], FAR)
        return {
            "nearest_first": np.minimum(self._to[..., :n].min(axis=-1), FAR),
            "nearest_second": np.minimum(open_second.min(axis=-1), FAR),
        }

    def counterfactual_agent_signals(self, signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Without agent ``i`` its own row reads ``FAR`` (nobody there); the others' are theirs."""
        alone = np.eye(next(iter(signals.values())).shape[-1], dtype=bool)
        return {name: np.where(alone, FAR, v[..., None, :]) for name, v in signals.items()}

    def observations(self, frame: Frame, parts: tuple[np.ndarray, ...]) -> np.ndarray:
        """Each agent's view with the landmark pairs ranked by its distance to their current
        goal and the other agents by their distance to it (the module docstring's table)."""
        position, velocity, first, second = parts
        n = position.shape[-2]
        lead = position.shape[:-2]
        visited = frame.visited_first
        goals = current_goals(first, second, visited)
        rank = np.argsort(np.where(visited[..., None, :], self._to[..., n:], self._to[..., :n]), axis=-1)
        pairs = np.stack([first, second, goals], axis=-2)  # [..., pair, 3, 2]
        ranked = np.take_along_axis(pairs[..., None, :, :, :], rank[..., :, :, None, None], axis=-3)
        ranked = ranked - position[..., :, None, None, :]  # [..., agent, pair by rank, 3, 2]
        ranked = np.swapaxes(ranked, -3, -2).reshape(*lead, n, 3, 2 * n)  # first_rel, second_rel, goal_rel
        visited_ranked = np.take_along_axis(np.broadcast_to(visited[..., None, :], rank.shape), rank, axis=-1)
        others = others_by_distance(position, frame.gaps)
        return np.concatenate(
            [velocity, position, ranked[..., 0, :], ranked[..., 1, :], visited_ranked, ranked[..., 2, :], others],
            axis=-1,
        )


class raw_env(TwoStageEnv):  # noqa: N801 (mpe2's name)
    scenario_class = Scenario
    env_name = "simple_spread2_v0"
    spec = "simple_spread2"


env = make_env(raw_env)
parallel_env = parallel_wrapper_fn(env, "simple_spread2")


def others_by_distance(position: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """``[..., N, 2 (N - 1)]``: each agent's view of the other agents' positions, relative to its
    own, nearest first (``gaps`` ``[..., N, N]``: the distances between them)."""
    n = position.shape[-2]
    relative = position[..., None, :, :] - position[..., :, None, :]  # [..., agent, other, 2]
    nearest = np.argsort(gaps + np.diag(np.full(n, np.inf)), axis=-1)[..., : n - 1]  # itself last
    picked = np.take_along_axis(relative, nearest[..., None], axis=-2)
    return picked.reshape(*position.shape[:-2], n, 2 * (n - 1))
