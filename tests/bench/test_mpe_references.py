"""``bench.mpe_references``: the scripted references run through the training's evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from bench.mpe_references import REFERENCES, main, references
from envs.mpe import simple_spread2
from envs.mpe.expert import expert_policy
from stlmarl.rllib.evaluation import EVAL_SEED_BASE

EPISODES = 4


@pytest.fixture(scope="module")
def spread():
    return references("simple_spread2", episodes=EPISODES)


def test_the_local_row_is_the_rule_run_by_hand_on_the_held_out_episodes(spread):
    """The bench's local rule scores what the rule does when run by hand on the same seeds."""
    env = simple_spread2.parallel_env(N=3, shield=True)
    policy = expert_policy(env, local=True)
    covered, visited = [], []
    for k in range(EPISODES):
        obs, infos = env.reset(seed=EVAL_SEED_BASE + k)
        while env.agents:
            obs, _, _, _, infos = env.step(policy(obs))
        covered += [infos[a]["covered_second"] for a in env.possible_agents]
        visited += [infos[a]["visited_first"] for a in env.possible_agents]
    assert spread["local"]["covered_second"] == pytest.approx(np.mean(covered))
    assert spread["local"]["visited_first"] == pytest.approx(np.mean(visited))


def test_the_references_are_ordered_and_shielded(spread):
    assert list(spread) == list(REFERENCES["simple_spread2"])
    assert all(row["collisions"] == 0 for row in spread.values())
    assert spread["expert"]["stl_return"] > spread["local"]["stl_return"] > spread["random"]["stl_return"]
    assert spread["expert"]["covered_second"] > spread["random"]["covered_second"]


def test_the_table_is_printed_and_bad_flags_are_named(capsys):
    main(["--scenario", "simple_coordination2", "--episodes", "2"])
    out = capsys.readouterr().out
    assert "| expert |" in out
    assert "| random |" in out
    assert "| local |" not in out  # Simple Coordination II's landmarks are assigned: no local rule
    with pytest.raises(SystemExit):
        main(["--episodes", "0"])
    assert "--episodes and --N must be positive" in capsys.readouterr().err
    with pytest.raises(ValueError, match="scenario"):
        references("traffic_jam")
