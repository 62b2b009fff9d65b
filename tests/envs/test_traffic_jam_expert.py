"""The scripted expert: only allowed actions, and agents through the narrow road."""

from __future__ import annotations

import numpy as np
import pytest

from envs import traffic_jam
from envs.traffic_jam.expert import expert_policy


def run(env, seed: int) -> tuple[np.ndarray, bool]:
    policy = expert_policy(env)
    obs, _ = env.reset(seed=seed)
    while env.agents:
        actions = policy(obs)
        assert set(actions) == set(env.agents)
        for agent, action in actions.items():
            assert obs[agent]["action_mask"][action], (seed, agent, action)  # never a masked action
        obs, *_ = env.step(actions)
    core = env.env.core
    return core.arrived.copy(), bool(core.collision)


def test_the_expert_gets_every_agent_through_in_traffic_jam():
    env = traffic_jam.parallel_env(shield=True)
    for seed in range(6):
        arrived, collision = run(env, seed)
        assert not collision
        assert arrived.all(), seed


def test_the_expert_gets_most_agents_through_in_expansion():
    env = traffic_jam.expansion_parallel_env(shield=True)
    arrived = [run(env, seed)[0] for seed in range(4)]
    assert np.mean(arrived) >= 0.9  # the target; bench.shield_safety, 200 seeds: see its expert row
    assert env.shield.total.fallbacks == 0


def test_the_expert_needs_a_shielded_env():
    with pytest.raises(TypeError, match="shield=True"):
        expert_policy(traffic_jam.parallel_env())
