"""The PettingZoo -> RLlib MultiAgentEnv adapter."""

from __future__ import annotations

import numpy as np
import pytest

from envs import traffic_jam
from stlmarl.rllib.env import OBSERVATION, STATE, ParallelEnvAdapter


def run_random_episode(env: ParallelEnvAdapter, seed: int):
    rng = np.random.default_rng(seed)
    observations, infos = env.reset(seed=seed)
    steps = [(observations, None, None, None, infos)]
    while env.agents:
        actions = {a: int(rng.integers(env.action_spaces[a].n)) for a in env.agents}
        steps.append(env.step(actions))
    return steps


def test_agent_order_is_fixed_and_spaces_hold_every_observation():
    env = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3))
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2"]
    for observations, *_ in run_random_episode(env, seed=3):
        for agent, obs in observations.items():
            assert env.observation_spaces[agent].contains(obs), agent


def test_finished_agents_leave_with_their_last_step():
    env = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3))
    steps = run_random_episode(env, seed=1)
    gone: set[str] = set()
    for observations, rewards, terminateds, truncateds, infos in steps[1:]:
        assert not gone & set(observations), "an agent that left came back"
        assert set(observations) == set(rewards) == set(infos)
        assert set(terminateds) == set(truncateds) == set(observations) | {"__all__"}
        gone |= {a for a in observations if terminateds[a] or truncateds[a]}
    last = steps[-1]
    assert last[2]["__all__"] or last[3]["__all__"]
    assert gone == set(env.possible_agents)


def test_state_is_the_global_state_plus_the_agent_one_hot():
    env = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3))
    observations, _ = env.reset(seed=0)
    state = env.env.state()
    for i, agent in enumerate(env.possible_agents):
        s = observations[agent][STATE]
        np.testing.assert_allclose(s[: len(state)], state, rtol=1e-6)
        np.testing.assert_array_equal(s[len(state) :], np.eye(3)[i])
    plain = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3), critic_state=False)
    observations, _ = plain.reset(seed=0)
    assert set(observations["agent_0"]) == {OBSERVATION}


def test_rewards_are_the_envs_per_agent_rewards():
    env = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3))
    reference = traffic_jam.parallel_env(n_agents=3)
    env.reset(seed=5)
    reference.reset(seed=5)
    for _ in range(10):
        actions = dict.fromkeys(env.agents, 4)
        _, rewards, *_ = env.step(actions)
        _, expected, *_ = reference.step(actions)
        assert rewards == pytest.approx(expected)


def test_seed_streams_differ_across_runs_workers_and_sub_envs():
    def first_state(key):
        env = ParallelEnvAdapter(traffic_jam.parallel_env(n_agents=3), seed_key=key)
        env.reset(seed=0)
        return env.env.state()

    keys = [(0, 1, 0), (1, 1, 0), (0, 2, 0), (0, 1, 1)]
    states = [first_state(k) for k in keys]
    for i in range(len(keys)):
        for j in range(i):
            assert not np.allclose(states[i], states[j]), (keys[i], keys[j])
    np.testing.assert_array_equal(first_state((0, 1, 0)), states[0])  # and each is reproducible


def test_an_env_without_state_cannot_feed_a_central_critic():
    class NoState:
        possible_agents = ("a",)

        def observation_space(self, agent):
            return traffic_jam.parallel_env().observation_space("agent_0")

        def action_space(self, agent):
            return traffic_jam.parallel_env().action_space("agent_0")

    with pytest.raises(TypeError, match="state"):
        ParallelEnvAdapter(NoState())
