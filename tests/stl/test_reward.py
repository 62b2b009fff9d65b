"""The windowed STL reward a spec pays (stlmarl.stl.reward): the window, its incremental ring,
the payment modes, the team share."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlmarl.metrics import EpisodeScore
from stlmarl.stl import STLError, load_spec
from stlmarl.stl.reward import (
    BIAS_TERM,
    SignalWindow,
    end_payment,
    every_step_payment,
    payment_terms,
    potential,
    score,
    score_windows,
    team_mix,
    window_reward,
    window_robustness,
)

from .test_spec import TOY, _with


def test_reward_is_weighted_clipped_robustness_over_the_last_window():
    spec = load_spec(TOY)
    x = np.array([[9.0, 5.0, 3.0, 2.0, 4.0], [0.0, 0.0, 9.0, 9.0, 9.0]])
    y = np.array([[1.0, 1.0, 2.0, 3.0, -1.0], [5.0, 6.0, 7.0, 8.0, 9.0]])
    # last 3 steps: agent 0 x=[3,2,4] -> G(x>=1)=1 ; y=[2,3,-1] -> F(y<=0)=1
    #               agent 1 x=[9,9,9] -> 8 clipped to 1.5 ; y=[7,8,9] -> -7
    expected = np.array([2.0 * 1 - 0.5 * 1 + 0.5, 2.0 * 1.5 - 0.5 * -7 + 0.5])
    np.testing.assert_allclose(window_reward(spec, {"x": x, "y": y}), expected)
    rob = window_robustness(spec, {"x": x, "y": y})
    np.testing.assert_allclose(rob["safe"], [1.0, 8.0])  # unclipped
    # at the start of an episode the window is shorter
    np.testing.assert_allclose(
        window_reward(spec, {"x": x[:, :1], "y": y[:, :1]}), [2 * 1.5 - 0.5 * -1 + 0.5, 2 * -1 - 0.5 * -5 + 0.5]
    )


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2**31 - 1))
def test_incremental_window_equals_the_full_trajectory(steps, seed):
    spec = load_spec(TOY)
    rng = np.random.default_rng(seed)
    traj = {"x": rng.normal(size=(4, steps)), "y": rng.normal(size=(4, steps))}
    window = SignalWindow(spec, (4,))
    for t in range(steps):
        window.push({"x": traj["x"][:, t], "y": traj["y"][:, t], "unused": 0.0})
        expected = window_reward(spec, {k: v[:, : t + 1] for k, v in traj.items()})
        np.testing.assert_allclose(window.reward(), expected, rtol=0, atol=1e-12)
    assert len(window) == min(steps, spec.window)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(1, 8), min_size=1, max_size=7), st.integers(0, 2**31 - 1))
def test_windows_scored_together_equal_each_scored_alone(lengths, seed):
    """score_windows stacks windows of one length and scores them at once: same numbers as
    each window's own score, in the input order (lengths past the window size coincide)."""
    spec = load_spec(TOY)
    rng = np.random.default_rng(seed)
    windows = []
    for steps in lengths:
        window = SignalWindow(spec, (2,))
        for _ in range(steps):
            window.push({"x": rng.normal(size=2), "y": rng.normal(size=2)})
        windows.append(window)
    for window, (reward, robustness) in zip(windows, score_windows(windows), strict=True):
        expected_reward, expected_robustness = window.score()
        np.testing.assert_array_equal(reward, expected_reward)
        assert robustness.keys() == expected_robustness.keys()
        for name, rho in robustness.items():
            np.testing.assert_array_equal(rho, expected_robustness[name])


def test_score_windows_refuses_windows_of_different_specs():
    first, other = SignalWindow(load_spec(TOY)), SignalWindow(load_spec(TOY))
    for window in (first, other):
        window.push({"x": 1.0, "y": 0.0})
    with pytest.raises(STLError, match="one spec"):
        score_windows([first, other])


def test_window_errors():
    window = SignalWindow(load_spec(TOY), (2,))
    with pytest.raises(STLError, match="empty"):
        window.reward()
    with pytest.raises(STLError, match=r"missing signal\(s\) 'y'.*given: x"):
        window.push({"x": [1.0, 2.0]})
    with pytest.raises(STLError, match="'x' has shape \\[3\\]"):
        window.push({"x": [1.0, 2.0, 3.0], "y": [0.0, 0.0]})


def test_team_share_mixes_each_reward_with_the_present_agents_mean():
    own = np.array([1.0, 2.0, 6.0, 100.0])
    present = np.array([True, True, True, False])
    assert team_mix(load_spec(TOY), own, present) is own  # default 0: untouched
    half = team_mix(load_spec(_with(team_share=0.5)), own, present)
    assert half[:3] == pytest.approx([0.5 * 1 + 0.5 * 3, 0.5 * 2 + 0.5 * 3, 0.5 * 6 + 0.5 * 3])  # mean of present: 3
    team = team_mix(load_spec(_with(team_share=1.0)), own, present)
    assert team[:3] == pytest.approx([3.0, 3.0, 3.0])
    assert team_mix(load_spec(_with(team_share=1.0)), own, np.zeros(4, dtype=bool)) is own  # nobody present


def test_a_formula_paid_at_end_is_left_out_of_the_step_reward_and_paid_by_end_reward():
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    data["formulas"][1].update(paid="at_end", weight=4.0, clip=3.0)
    spec, plain = load_spec(data), load_spec(TOY)
    assert [f.name for f in spec.at_end] == ["goal"]
    assert plain.at_end == ()
    assert spec["safe"].paid == "every_step"
    x = np.array([[9.0, 5.0, 3.0, 2.0, 4.0], [0.0, 0.0, 9.0, 9.0, 9.0]])
    y = np.array([[1.0, 1.0, 2.0, 3.0, -1.0], [5.0, 6.0, 7.0, 8.0, 9.0]])
    reward, robustness = score(spec, {"x": x, "y": y})
    np.testing.assert_allclose(reward, [2.0 * 1 + 0.5, 2.0 * 1.5 + 0.5])  # safe only, plus the bias
    np.testing.assert_allclose(robustness["goal"], [1.0, -7.0])  # still evaluated, unclipped
    np.testing.assert_allclose(end_payment(spec, robustness), [4.0 * 1.0, 4.0 * -3.0])  # clipped to 3
    assert end_payment(plain, window_robustness(plain, {"x": x, "y": y})) == 0.0


def test_a_formula_paid_as_progress_is_left_out_of_the_step_reward_and_gives_the_potential():
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    data["formulas"][1].update(paid="progress", weight=4.0, clip=3.0)
    spec = load_spec(data)
    assert [f.name for f in spec.progress] == ["goal"]
    assert spec.at_end == ()
    x, y = np.array([[3.0, 2.0, 4.0], [9.0, 9.0, 9.0]]), np.array([[2.0, 3.0, -1.0], [7.0, 8.0, 9.0]])
    reward, robustness = score(spec, {"x": x, "y": y})
    np.testing.assert_allclose(reward, [2.0 * 1 + 0.5, 2.0 * 1.5 + 0.5])
    np.testing.assert_allclose(potential(spec, robustness), [4.0 * 1.0, 4.0 * -3.0])
    assert end_payment(spec, robustness) == 0.0


def test_task_spec_keeps_the_task_formulas_and_step_reward_is_the_reward_from_robustness():
    spec = load_spec(_with(credit="difference"))
    assert spec.credit == "difference"
    assert load_spec(TOY).credit == "own"
    task = spec.task_spec
    assert [f.name for f in task.formulas] == ["goal"]
    assert (task.bias, task.credit, task.team_share) == (0.0, "own", 0.0)
    signals = {"x": np.array([[2.0, 0.5, 3.0], [1.0, 1.0, 1.0]]), "y": np.array([[1.0, -1.0, 2.0], [3.0, 2.0, 1.0]])}
    reward, robustness = score(spec, signals)
    np.testing.assert_allclose(every_step_payment(spec, robustness), reward)  # bias 0.5 included
    np.testing.assert_allclose(every_step_payment(task, robustness), window_reward(task, signals))
    # eventually (y <= 0): -min y
    np.testing.assert_allclose(window_reward(task, signals), -0.5 * np.array([1.0, -1.0]))


@settings(max_examples=30, deadline=None)
@given(
    paid=st.sampled_from(["every_step", "at_end", "progress"]),
    lengths=st.tuples(st.integers(1, 7), st.integers(1, 7)),
    seed=st.integers(0, 2**16),
)
def test_payment_terms_add_up_to_what_each_agent_is_paid_each_step(paid, lengths, seed):
    """Split by formula over each agent's episode (agents ending at different steps), the terms
    sum to the rewards EpisodeScore pays step by step."""
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    data["formulas"][1].update(paid=paid, weight=4.0, clip=3.0)
    spec = load_spec(data)
    agents = ["a", "b"]
    rng = np.random.default_rng(seed)
    score = EpisodeScore(spec, agents, record_robustness=True)

    def infos(live):
        return {a: {"stl_signals": {"x": rng.normal(1, 1), "y": rng.normal(0, 2)}} for a in live}

    score.start(infos(agents))
    paid_steps: dict[str, list[float]] = {a: [] for a in agents}
    for t in range(max(lengths)):
        live = [a for a, n in zip(agents, lengths, strict=True) if t < n]
        ended = [a for a, n in zip(agents, lengths, strict=True) if t == n - 1]
        for agent, reward in score.step(infos(live), ended).items():
            paid_steps[agent].append(reward)
    for i, agent in enumerate(agents):
        rho = {name: np.array([h[name][i] for h in score.robustness_history]) for name in ("safe", "goal")}
        rho = {name: r[~np.isnan(r)] for name, r in rho.items()}
        terms = payment_terms(spec, rho)
        assert set(terms) == {BIAS_TERM, "safe", "goal"}
        np.testing.assert_allclose(sum(terms.values()), paid_steps[agent], rtol=1e-12, atol=1e-12)
        assert terms["goal"].shape == (lengths[i],)
        if paid == "at_end":
            assert np.all(terms["goal"][:-1] == 0.0)


def test_payment_terms_refuses_robustness_of_different_lengths():
    with pytest.raises(STLError, match="one \\[T\\] robustness array per formula"):
        payment_terms(load_spec(TOY), {"safe": np.zeros(3), "goal": np.zeros(4)})
