"""``bench.mpe_clone``: the references cloned into MAPPO's actor shape, scored by the evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from bench.mpe_clone import agreement, clone, demonstrations, greedy, greedy_actions, main
from envs.mpe import simple_spread2

DEMOS = range(100)  # 7,500 agent-steps: enough for 70% agreement at 40 epochs (untrained: 23%)
HELD_OUT = range(100, 110)


def shielded():
    return simple_spread2.parallel_env(N=3, shield=True)


@pytest.fixture(scope="module")
def expert_demos():
    return demonstrations(shielded, {}, DEMOS), demonstrations(shielded, {}, HELD_OUT)


def test_demonstrations_are_every_agent_step_with_allowed_actions(expert_demos):
    (views, masks, actions), _ = expert_demos
    assert views.shape == (len(DEMOS) * 25 * 3, 4 + 7 * 3 + 2 * 2)  # the view's layout (module docstring)
    assert masks.shape == (len(views), 5)
    assert np.all(masks[np.arange(len(actions)), actions] == 1)  # the expert keeps to the shield
    assert 0 < np.mean(masks == 0) < 0.5  # the shield did mask some actions, so the masks are real


def test_the_clone_learns_the_reference_on_episodes_it_never_saw(expert_demos):
    demos, held_out = expert_demos
    untrained = agreement(clone(demos, (64, 64), epochs=0), held_out)
    trained = agreement(clone(demos, (64, 64), epochs=40), held_out)
    assert trained > 0.6, (trained, untrained)
    assert untrained < 0.4, (trained, untrained)


def test_greedy_never_picks_a_masked_action(expert_demos):
    demos, _ = expert_demos
    net = clone(demos, (16,), epochs=1)
    views = demos[0][:50]
    favourite = greedy_actions(net, views, np.ones((50, 5), np.float32))
    masks = np.ones((50, 5), np.float32)
    masks[np.arange(50), favourite] = 0  # forbid each row's favourite
    chosen = greedy_actions(net, views, masks)
    assert np.all(chosen != favourite)
    assert np.all(masks[np.arange(50), chosen] == 1)
    acted = greedy(net)({"agent_0": {"observation": views[0], "action_mask": masks[0]}})
    assert acted == {"agent_0": int(chosen[0])}


def test_the_table_is_printed_and_bad_flags_are_named(capsys):
    main(["--scenario", "simple_coordination2", "--demos", "10", "--episodes", "2", "--hidden", "16"])
    out = capsys.readouterr().out
    assert "clones (16 tanh) of 10 demonstration episodes" in out
    assert "| expert |" in out
    assert "| random |" not in out  # the floor is not cloned
    with pytest.raises(SystemExit):
        main(["--hidden", "64", "0"])
    assert "must be positive" in capsys.readouterr().err
