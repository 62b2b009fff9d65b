"""The scripted MPE expert: allowed actions only, and far better than random under the shield."""

from __future__ import annotations

import numpy as np
import pytest

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy, least_total_assignment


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


def outcomes(module, policy_name: str, episodes: int = 30) -> tuple[float, float, int]:
    env = module.parallel_env(N=3, shield=True)
    expert = expert_policy(env)
    rng = np.random.default_rng(0)
    covered = visited = crashed = 0
    for seed in range(episodes):
        obs, infos = env.reset(seed=seed)
        while env.agents:
            if policy_name == "expert":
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
