"""
# Simple Coordination II

| | |
| --- | --- |
| Agents | `agent_0` .. `agent_{N-1}` (N = 3 by default) |
| Actions | Discrete(5): 0 stay, 1 left (-x), 2 right (+x), 3 down (-y), 4 up (+y) (mpe2's order) |
| Observation | Box(11 + 2(N-1)): `[self_vel, self_pos, first_rel, second_rel, visited_first, goal_rel, others_rel]` |
| State | all observations, concatenated (mpe2's `state()`) |
| Spec | `envs/specs/simple_coordination2.yaml` |

Agent `i` has two landmarks of its own: it must visit its stage-1 landmark (come within 0.1),
then cover its stage-2 landmark, without touching another agent (the paper's "MPE Testbed").
`first_rel` and `second_rel` are its landmarks' positions relative to it, `visited_first` is 1
once it has visited the first, and `goal_rel` is its current goal relative to it: `first_rel`
until the visit, then `second_rel` (without it, PPO agents learned the visit and then hovered:
the switch of goals had to be read off a single flag; see docs/scenarios/mpe.md).
Episodes last `max_cycles` steps (25); nothing ends them early.
Agents start at rest at least 0.3 apart; each stage's landmarks are at least 0.3 apart.

Reward (the paper's baseline): the team's `-c1 sum_i |p_i - goal_i| + c2 sum_i |p_i - other_i|`
(goal: agent `i`'s stage-1 landmark until visited, then its stage-2 landmark; other: the one not
its goal), mixed with each agent's `-collision_penalty` per agent touching it by `local_ratio`
as mpe2 mixes them.

Infos per agent: `stl_signals` (`dist_first`, `dist_second`, `visited_first`, the shield
backup's gap `brake_gap` (`coast_gap` with the spec's `shield.backup: coast`),
`dist_nearest_agent`), `collision`, `crashed`, `visited_first`, `covered_second`.

### Arguments

``` python
simple_coordination2.parallel_env(N=3, local_ratio=0.5, max_cycles=25, c1=1.0, c2=0.1,
                                  collision_penalty=1.0, render_mode=None, backend="compiled", shield=False,
                                  spec=None)
```

`N`: number of agents (and of landmarks per stage). `local_ratio`: weight of the local
(collision) reward against the global one. `c1`, `c2`, `collision_penalty`: the baseline
reward's coefficients (ours; the paper does not print them). `spec`: a user's STL spec file
instead of the default (its `eps_1`, `eps_2` and `D_safe`, and the shield's formula).
`backend`: `"compiled"` steps the world in one compiled call (`envs.mpe.compiled`, positions
and velocities as mpe2's to 1e-9), `"mpe2"` through PettingZoo's AEC-to-parallel conversion
(the reference). `shield`: observations become
`{"observation", "action_mask"}` of the STL safety shield (`envs.shielded`).
"""

from __future__ import annotations

import numpy as np
from mpe2._mpe_utils.simple_env import make_env

from .core import (
    Frame,
    StagedWorld,
    TwoStageScenario,
    current_goals,
    others_relative,
)
from .parallel import parallel_wrapper_fn
from .raw import TwoStageEnv


class Scenario(TwoStageScenario):
    SIGNALS = ("dist_first", "dist_second")

    def colors(self, world: StagedWorld) -> None:
        """Agent ``i`` and its landmarks share a colour: stage 1 light, stage 2 dark."""
        for i, agent in enumerate(world.agents):
            color = self.COLORS[i % len(self.COLORS)]
            agent.color = color
            world.first_landmarks[i].color = 0.5 + 0.5 * color
            world.second_landmarks[i].color = 0.6 * color

    def stage_distances(self, position: np.ndarray, first: np.ndarray, second: np.ndarray):
        """Agent ``i``'s distances to its own landmarks."""
        return np.linalg.norm(position - first, axis=-1), np.linalg.norm(position - second, axis=-1)

    def observations(self, frame: Frame, parts: tuple[np.ndarray, ...]) -> np.ndarray:
        position, velocity, first, second = parts
        goal = current_goals(first, second, frame.visited_first)
        return np.concatenate(
            [
                velocity,
                position,
                first - position,
                second - position,
                frame.visited_first[..., None],
                goal - position,
                others_relative(position),
            ],
            axis=-1,
        )


class raw_env(TwoStageEnv):  # noqa: N801 (mpe2's name)
    scenario_class = Scenario
    env_name = "simple_coordination2_v0"
    spec = "simple_coordination2"


env = make_env(raw_env)
parallel_env = parallel_wrapper_fn(env, "simple_coordination2")
