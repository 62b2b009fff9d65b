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
The observation holds every landmark's position relative to the agent, in landmark order,
every landmark's `visited_first` (`visited`), and `goal_rel`: each landmark pair's current goal
relative to the agent (stage-1 landmark `i` until it is visited, then stage-2 landmark `i`; as
in Simple Coordination II). Episodes last `max_cycles` steps (25). Agents start at rest at least
0.3 apart; each stage's landmarks are at least 0.3 apart.

Reward (the paper's baseline): the team's `-c1 sum_i min_j |p_j - goal_i| + c2 sum_i min_j
|p_j - other_i|` (goal: stage-1 landmark `i` until visited, then stage-2 landmark `i`; other:
the one not the goal), mixed with each agent's `-collision_penalty` per agent touching it by
`local_ratio` as mpe2's simple_spread mixes them.

Infos per agent: `stl_signals` (`cover_first`, `cover_second`, `visited_first`, `coast_gap`,
`dist_nearest_agent`), `collision`, `crashed`, `visited_first`, `covered_second`.

### Arguments

``` python
simple_spread2.parallel_env(N=3, local_ratio=0.5, max_cycles=25, c1=1.0, c2=0.1,
                            collision_penalty=1.0, render_mode=None, shield=False, spec=None)
```

As for Simple Coordination II (`envs.mpe.simple_coordination2`).
"""

from __future__ import annotations

import numpy as np
from mpe2._mpe_utils.simple_env import make_env

from .core import (
    Frame,
    StagedWorld,
    TwoStageEnv,
    TwoStageScenario,
    current_goals,
    others_relative,
    parallel_wrapper_fn,
)


class Scenario(TwoStageScenario):
    SIGNALS = ("cover_first", "cover_second")

    def stage_distances(self, position: np.ndarray, first: np.ndarray, second: np.ndarray):
        """Landmark ``i``'s distance to the nearest agent, per stage."""
        to_first = np.linalg.norm(position[:, None] - first[None, :], axis=-1)  # [agent, landmark]
        to_second = np.linalg.norm(position[:, None] - second[None, :], axis=-1)
        return to_first.min(axis=0), to_second.min(axis=0)

    def observations(self, world: StagedWorld, frame: Frame, parts: tuple[np.ndarray, ...]) -> np.ndarray:
        position, velocity, first, second = parts
        n = len(position)

        def relative(landmarks: np.ndarray) -> np.ndarray:  # [N, 2N]: every landmark, from every agent
            return (landmarks[None, :] - position[:, None]).reshape(n, 2 * n)

        visited = np.broadcast_to(frame.visited_first.astype(float), (n, n))
        goals = current_goals(first, second, frame.visited_first)
        parts = [velocity, position, relative(first), relative(second), visited, relative(goals)]
        return np.concatenate([*parts, others_relative(position)], axis=1)


class raw_env(TwoStageEnv):  # noqa: N801 (mpe2's name)
    scenario_class = Scenario
    env_name = "simple_spread2_v0"
    spec = "simple_spread2"


env = make_env(raw_env)
parallel_env = parallel_wrapper_fn(env, "simple_spread2")
