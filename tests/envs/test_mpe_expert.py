"""The scripted MPE expert: allowed actions only, and far better than random under the shield."""

from __future__ import annotations

import numpy as np
import pytest

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy, least_total_assignment, nearest_free_goals, nearest_goals


def test_least_total_assignment_is_the_optimum():
    rng = np.random.default_rng(0)
    cost = rng.uniform(0, 1, (5, 5))
    best = least_total_assignment(cost)
    assert sorted(best) == list(range(5))
    total = cost[np.arange(5), best].sum()
    for _ in range(200):  # no random permutation does better
        perm = rng.permutation(5)
        assert cost[np.arange(5), perm].sum() >= total - 1e-12
    with pytest.raises(ValueError, match="at most 7"):
        least_total_assignment(np.zeros((8, 8)))


def test_nearest_free_goal_is_the_nearest_no_other_agent_is_nearer_to():
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    position = np.array([[0.1, 0.0], [0.3, 0.0], [0.9, 0.9]])
    # agent 0 is nearest to goal 0; agent 1 is nearer to goal 1 than agent 2 (0.7 < 0.906); agent 2
    # has goal 2 to itself (0.9 against agent 1's 1.044)
    np.testing.assert_allclose(nearest_free_goals(position, goals), goals[[0, 1, 2]])
    # agent 0 is nearest to goals 0 and 2 and takes the nearer; agent 2 is nearest to goal 1; agent
    # 1 is nearest to none and takes its nearest goal, 0
    crowded = np.array([[0.1, 0.0], [0.2, 0.0], [0.25, 0.0]])
    np.testing.assert_allclose(nearest_free_goals(crowded, goals), goals[[0, 0, 1]])


def outcomes(module, policy_name: str, episodes: int = 30) -> tuple[float, float, int]:
    env = module.parallel_env(N=3, shield=True)
    expert = expert_policy(env, local=policy_name in ("local", "nearest"), free=policy_name != "nearest")
    rng = np.random.default_rng(0)
    covered = visited = crashed = 0
    for seed in range(episodes):
        obs, infos = env.reset(seed=seed)
        while env.agents:
            if policy_name in ("expert", "local", "nearest"):
                actions = expert(obs)
                for agent, action in actions.items():
                    assert obs[agent]["action_mask"][action] == 1  # only allowed actions
            else:
                actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            obs, _, _, _, infos = env.step(actions)
        covered += sum(i["covered_second"] for i in infos.values())
        visited += sum(i["visited_first"] for i in infos.values())
        crashed += sum(i["crashed"] for i in infos.values())
    return covered / (3 * episodes), visited / (3 * episodes), crashed


@pytest.mark.parametrize(
    ("module", "least_covered"), [(simple_coordination2, 0.25), (simple_spread2, 0.6)], ids=["coordination", "spread"]
)
def test_the_expert_does_both_stages_far_better_than_random(module, least_covered):
    covered, visited, crashed = outcomes(module, "expert")
    random_covered, random_visited, _ = outcomes(module, "random")
    assert crashed == 0
    assert covered >= least_covered
    assert visited >= random_visited + 0.4
    assert covered >= random_covered + 0.2


def test_the_local_rule_covers_without_an_assignment_and_less_than_the_expert():
    covered, visited, crashed = outcomes(simple_spread2, "local")
    expert_covered, _, _ = outcomes(simple_spread2, "expert")
    assert crashed == 0
    assert visited >= 0.7
    assert 0.3 <= covered < expert_covered


def test_the_nearest_goal_rule_lets_two_agents_chase_one_goal_and_covers_less_than_the_local_rule():
    crowded = np.array([[0.1, 0.0], [0.2, 0.0], [0.25, 0.0]])
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(nearest_goals(crowded, goals), goals[[0, 0, 0]])
    covered, _, crashed = outcomes(simple_spread2, "nearest")
    local_covered, _, _ = outcomes(simple_spread2, "local")
    assert crashed == 0
    assert covered < local_covered
    with pytest.raises(ValueError, match="local=True"):
        expert_policy(simple_spread2.parallel_env(N=3), free=False)
