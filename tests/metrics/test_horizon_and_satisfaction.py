"""The horizon STL return (a crash never pays) and the whole-episode satisfaction rates of
:class:`stlmarl.metrics.EpisodeScore`, on hand-built traces with the answers worked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlmarl.metrics import EpisodeScore, episode_horizon
from stlmarl.stl import load_spec


def toy(paid: str = "every_step"):
    return load_spec(
        {
            "name": "toy",
            "window": 3,
            "bias": -1.0,
            "signals": {"gap": "", "dist": ""},
            "formulas": [
                {"name": "safe", "role": "safety", "weight": 1.0, "clip": 2.0, "formula": "always (gap >= 1)"},
                {"name": "goal", "role": "task", "weight": 0.5, "paid": paid, "formula": "eventually (dist <= 0)"},
            ],
        }
    )


def info(gap: float, dist: float, **flags) -> dict:
    return {"stl_signals": {"gap": gap, "dist": dist}, **flags}


def play(score: EpisodeScore, steps: list[dict[str, dict]]) -> dict[str, float]:
    """Reset with ``steps[0]``, then each step's infos; an agent ends at its last step."""
    score.start(steps[0])
    for t, infos in enumerate(steps[1:], 1):
        later = steps[t + 1] if t + 1 < len(steps) else {}
        score.step(infos, [agent for agent in infos if agent not in later])
    return score.summary()


# agent a crashes at step 2; agent b arrives at step 3; the horizon is 5 steps
EPISODE = [
    {"a": info(5, 4), "b": info(5, 3)},
    {"a": info(3, 3), "b": info(3, 2)},
    {"a": info(0.5, 2, crashed=True), "b": info(4, 1)},
    {"b": info(4, 0, arrived=True)},
]


def test_the_horizon_return_against_a_hand_computation():
    summary = play(EpisodeScore(toy(), ["a", "b"], horizon=5), EPISODE)
    # window rewards -1 + clip(min gap - 1, 2) + 0.5 max(-dist): a -0.5, -2.5; b 0, 0.5, 1
    assert summary["stl_return/a"] == pytest.approx(-3.0)
    assert summary["stl_return/b"] == pytest.approx(1.5)
    # a crashed with 3 steps left: each pays the lowest, -1 - 2 - 0.5 * 4 (4: the largest |rho_goal|,
    # a's window at the reset)
    assert summary["stl_return_horizon/a"] == pytest.approx(-3.0 + 3 * -5.0)
    assert summary["stl_return_horizon/b"] == pytest.approx(1.5 + 2 * 1.0)  # arrived: its last step's, twice
    assert summary["stl_return_horizon"] == pytest.approx(-18.0 + 3.5)
    assert summary["stl_return"] == pytest.approx(-1.5)  # the old column, which the crash made look good


def test_whole_episode_satisfaction_differs_from_the_share_of_steps():
    summary = play(EpisodeScore(toy(), ["a", "b"], horizon=5, record_trace=True), EPISODE)
    # a's whole trace: min gap 0.5 < 1 and never at the goal; b's: min gap 3, ends at dist 0
    assert summary["satisfaction/safe"] == 0.5
    assert summary["satisfaction/goal"] == 0.5
    assert summary["task_satisfaction"] == 0.5
    assert summary["safety_satisfaction"] == 0.5
    assert summary["step_satisfaction/safe"] == pytest.approx(4 / 5)  # windows: a at step 2 alone fails
    assert "satisfaction/safe" not in play(EpisodeScore(toy(), ["a", "b"]), EPISODE)  # training: no trace


def test_an_agent_that_ends_early_is_scored_on_its_own_trace_only():
    """Agent a leaves at step 1 satisfied; later steps of b (which would violate for a) do not count."""
    steps = [{"a": info(5, 1), "b": info(5, 3)}, {"a": info(5, 0, arrived=True), "b": info(5, 2)}]
    steps += [{"b": info(0.5, 1)}, {"b": info(2, 0)}]
    summary = play(EpisodeScore(toy(), ["a", "b"], horizon=3, record_trace=True), steps)
    assert summary["satisfaction/goal"] == 1.0  # both reach dist 0 at some step of their own
    assert summary["satisfaction/safe"] == 0.5  # b's gap 0.5
    assert summary["task_satisfaction"] == 1.0
    assert summary["safety_satisfaction"] == 0.5


@pytest.mark.parametrize("paid", ["every_step", "progress", "at_end"])
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_a_crash_is_never_worth_more_than_a_crash_free_continuation(paid, data):
    """Any continuation whose robustness stays within the bounds the crashed episode showed (the
    unclipped goal's largest |rho|; the safety formula is clipped) is worth at least the crash."""
    horizon = data.draw(st.integers(3, 12))
    crash_at = data.draw(st.integers(1, horizon - 1))
    gaps, dists = st.floats(-5.0, 10.0), st.floats(0.0, 10.0)
    prefix = [info(data.draw(gaps), data.draw(dists)) for _ in range(crash_at)]
    rest = [info(data.draw(gaps), data.draw(dists)) for _ in range(crash_at, horizon + 1)]
    spec = toy(paid)
    crashed = EpisodeScore(spec, ["a"], horizon=horizon)
    crash = [{"a": i} for i in prefix] + [{"a": {**rest[0], "crashed": True}}]
    worth = play(crashed, crash)["stl_return_horizon"]
    continued = EpisodeScore(spec, ["a"], horizon=horizon)
    other = play(continued, [{"a": i} for i in prefix + rest])["stl_return_horizon"]
    assume(continued._rho_bound["goal"] <= crashed._rho_bound["goal"])
    assert worth <= other + 1e-9


@pytest.mark.parametrize("paid", ["progress", "at_end"])
def test_the_crash_is_worth_exactly_the_worst_continuation(paid):
    """Tight: the goal is met when the agent crashes (its potential, or its end payment, at the
    most), and the continuation that keeps the worst gap and walks back to the farthest distance
    seen ends with the lowest: both are worth the same, so no crash-free continuation is worth
    less, and a crash that kept its payment would be worth more than this one."""
    far, horizon = 4.0, 10
    prefix = [info(5, far), info(5, far), info(5, far), info(5, 0), info(-1, 0)]  # |rho_goal| = 4 at step 1
    crash = [{"a": i} for i in prefix[:-1]] + [{"a": {**prefix[-1], "crashed": True}}]
    worst = [{"a": i} for i in prefix] + [{"a": info(-1, far)} for _ in range(horizon + 1 - len(prefix))]
    spec = toy(paid)
    crashed = play(EpisodeScore(spec, ["a"], horizon=horizon), crash)
    continued = play(EpisodeScore(spec, ["a"], horizon=horizon), worst)
    assert crashed["stl_return_horizon"] == pytest.approx(continued["stl_return_horizon"])
    assert crashed["stl_return"] > continued["stl_return"] - 1e-9 or paid == "at_end"  # per episode: no penalty


def test_the_envs_say_their_horizon():
    from envs.scenarios import get_scenario

    assert episode_horizon(get_scenario("traffic_jam").make_env(duration=40, shield=True)) == 40
    assert episode_horizon(get_scenario("simple_spread2").make_env(max_cycles=30)) == 30
    assert episode_horizon(object()) is None
    score = EpisodeScore(toy(), ["a"])
    with pytest.raises(ValueError, match="needs the episode's horizon"):
        score.horizon_returns()
    np.testing.assert_equal(score.lowest(), (-1.0 - 2.0 - 0.0, 0.0, 0.0))  # no |rho_goal| seen yet
