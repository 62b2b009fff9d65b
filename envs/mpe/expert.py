"""A scripted expert for Simple Coordination II and Simple Spread II: each agent heads for its
stage-1 landmark, then its stage-2 landmark, and stops on it.

>>> env = simple_spread2.parallel_env(N=3, shield=True)
>>> policy = expert_policy(env)
>>> obs, _ = env.reset(seed=0)
>>> while env.agents:
...     obs, *_ = env.step(policy(obs))

The expert is the platform's upper reference for the MPE tasks. It reads the world and the
shield's action masks (without them, every action is allowed) and only ever picks an allowed
action: the one that puts the agent nearest its target two steps ahead (mpe2's update, staying
in the second step). That accelerates, brakes in time and settles on the target. Targets:

- Simple Coordination II: agent ``i``'s own stage-1 landmark until visited, then its own stage-2
  landmark.
- Simple Spread II: at the episode's first step, agents are assigned stage-1 landmarks (the
  assignment of least total distance), and stage-1 landmarks are assigned stage-2 ones in the
  same way (the agent at stage-1 landmark ``k`` goes on to the stage-2 landmark assigned to
  ``k``). An agent heads for its stage-1 landmark until that landmark is visited.
- Simple Spread II with ``local=True``: no assignment; at every step each agent heads for the
  nearest current goal (stage-1 landmark ``k`` until visited, then stage-2 landmark ``k``) that
  no other agent is nearer to, or its nearest goal if there is none. Each agent needs only what
  its own observation holds (``goal_rel``, ``others_rel``): a decentralized reactive reference.
  With ``free=False`` as well, each agent heads for its nearest current goal, whoever else is
  nearer (two agents may chase one landmark): the rule MAPPO's version-5 policies match.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np


def least_total_assignment(cost: np.ndarray) -> np.ndarray:
    """``[N]``: the column for each row that minimizes the summed ``cost`` ``[N, N]``
    (exhaustive: N! permutations, for the handful of agents of these tasks)."""
    n = len(cost)
    if n > 7:
        raise ValueError(f"exhaustive assignment of {n} agents is too slow; at most 7")
    best = min(itertools.permutations(range(n)), key=lambda perm: cost[np.arange(n), perm].sum())
    return np.array(best)


def nearest_goals(position: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``[N, 2]``: for each agent (``position`` ``[N, 2]``), the nearest of ``goals`` ``[M, 2]``."""
    return goals[np.linalg.norm(position[:, None] - goals[None], axis=-1).argmin(axis=1)]


def nearest_free_goals(position: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``[N, 2]``: for each agent (``position`` ``[N, 2]``), the nearest of ``goals`` ``[M, 2]``
    that no other agent is nearer to, or its nearest goal if every goal has a nearer agent."""
    distance = np.linalg.norm(position[:, None] - goals[None], axis=-1)  # [agent, goal]
    free = distance <= distance.min(axis=0, keepdims=True)  # no other agent is nearer
    choice = np.where(free.any(axis=1), np.where(free, distance, np.inf).argmin(axis=1), distance.argmin(axis=1))
    return goals[choice]


def expert_policy(env, *, local: bool = False, free: bool = True) -> Callable[[dict], dict[str, int]]:
    """The expert for an MPE ``parallel_env`` (with ``shield=True`` it keeps to the masks);
    ``local``: Simple Spread II's decentralized rule instead of the assignment, ``free`` (with
    ``local``): its goal no other agent is nearer to, else simply its nearest (module docstring)."""
    if not free and not local:
        raise ValueError("free=False picks among the nearest goals: it needs local=True")
    raw = env.unwrapped
    model = raw.scenario_model()
    spread = raw.scenario.SIGNALS[0] == "cover_first"
    index = {agent: i for i, agent in enumerate(env.possible_agents)}
    plan: dict[str, np.ndarray] = {}

    def targets() -> np.ndarray:
        world = raw.world
        position, _, first, second = world.positions()
        if not spread:
            return np.where(world.visited_first[:, None], second, first)
        if local:
            pick = nearest_free_goals if free else nearest_goals
            return pick(position, np.where(world.visited_first[:, None], second, first))
        if raw.steps == 0 or not plan:  # a new episode: assign the landmarks
            dist = np.linalg.norm(position[:, None] - first[None], axis=-1)
            plan["first"] = least_total_assignment(dist)
            onward = least_total_assignment(np.linalg.norm(first[:, None] - second[None], axis=-1))
            plan["second"] = onward[plan["first"]]
        own_first = plan["first"]
        return np.where(world.visited_first[own_first][:, None], second[plan["second"]], first[own_first])

    def act(observations: dict) -> dict[str, int]:
        position, velocity, _, _ = raw.world.positions()
        goal = targets()
        actions = {}
        for agent, obs in observations.items():
            i = index[agent]
            allowed = np.flatnonzero(obs["action_mask"]) if isinstance(obs, dict) else np.arange(model.n_actions)
            v_next = velocity[i] * (1 - model.damping) + model.forces[allowed] / model.mass * model.dt
            ahead = position[i] + (velocity[i] + v_next) * model.dt  # [allowed, 2], two steps on
            actions[agent] = int(allowed[np.argmin(np.linalg.norm(ahead - goal[i], axis=1))])
        return actions

    return act
