"""Spec files, the windowed STL reward and its incremental window."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.scenarios import SCENARIOS, get_scenario
from envs.specs import SPEC_DIR, spec_path
from stlmarl.stl import STLError, STLSyntaxError, load_spec, score_windows

SPEC_FILES = sorted(SPEC_DIR.glob("*.yaml"))

TOY = {
    "name": "toy",
    "window": 3,
    "bias": 0.5,
    "constants": {"c": 1.0},
    "signals": {"x": "a signal", "y": "another"},
    "formulas": [
        {"name": "safe", "role": "safety", "weight": 2.0, "clip": 1.5, "formula": "always (x >= c)"},
        {"name": "goal", "role": "task", "weight": -0.5, "formula": "eventually (y <= 0)"},
    ],
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_trains_on_a_spec_that_loads(name):
    spec = load_spec(get_scenario(name).spec_path)
    assert spec.task or spec.safety  # formulas to reward and to shield with


@pytest.mark.parametrize("path", SPEC_FILES, ids=lambda p: p.stem)
def test_spec_files_parse_and_declare_their_signals(path):
    spec = load_spec(path)
    assert spec.name == path.stem
    assert spec.safety
    assert spec.task
    assert spec.signal_names <= set(spec.signals)
    for f in spec.formulas:
        assert f.formula.signals, f.name
    # a finite reward for a batch of 3 agents on a finite 40-step trajectory, +inf distances allowed
    rng = np.random.default_rng(0)
    signals = {n: rng.uniform(0, 20, size=(3, 40)) for n in spec.signal_names}
    for name, values in signals.items():
        if (name.startswith("dist_") and "front" in name) or name == "dist_nearest_agent":
            values[1] = np.inf
    reward = spec.reward(signals)
    assert reward.shape == (3,)
    assert np.all(np.isfinite(reward))


def test_traffic_jam_spec_is_the_papers():
    spec = load_spec(spec_path("traffic_jam"))
    assert [f.name for f in spec.formulas] == [
        "safe_distance",
        "turn_room",
        "reach_destination",
        "stop_before_narrow_road",
        "bounded_wait",
    ]
    assert [f.name for f in spec.safety] == ["safe_distance", "turn_room"]
    assert spec["turn_room"].weight == 0.0  # ours, for the shield only: the reward is the paper's four
    # phi_i1 on a hand-built step: 12 m behind a stopped car at 10 m/s, a_brake 5 -> 12 - 100/10
    one = {n: np.zeros((1, 1)) for n in spec.signal_names}
    one.update(speed=[[10.0]], dist_front=[[12.0]], speed_front=[[0.0]])
    one.update(dist_left_front=[[np.inf]], dist_right_front=[[np.inf]])
    assert spec["safe_distance"].formula.robustness(one) == pytest.approx([12 - 10 - 1.0])


def test_reward_is_weighted_clipped_robustness_over_the_last_window():
    spec = load_spec(TOY)
    x = np.array([[9.0, 5.0, 3.0, 2.0, 4.0], [0.0, 0.0, 9.0, 9.0, 9.0]])
    y = np.array([[1.0, 1.0, 2.0, 3.0, -1.0], [5.0, 6.0, 7.0, 8.0, 9.0]])
    # last 3 steps: agent 0 x=[3,2,4] -> G(x>=1)=1 ; y=[2,3,-1] -> F(y<=0)=1
    #               agent 1 x=[9,9,9] -> 8 clipped to 1.5 ; y=[7,8,9] -> -7
    expected = np.array([2.0 * 1 - 0.5 * 1 + 0.5, 2.0 * 1.5 - 0.5 * -7 + 0.5])
    np.testing.assert_allclose(spec.reward({"x": x, "y": y}), expected)
    rob = spec.robustness({"x": x, "y": y})
    np.testing.assert_allclose(rob["safe"], [1.0, 8.0])  # unclipped
    # at the start of an episode the window is shorter
    np.testing.assert_allclose(
        spec.reward({"x": x[:, :1], "y": y[:, :1]}), [2 * 1.5 - 0.5 * -1 + 0.5, 2 * -1 - 0.5 * -5 + 0.5]
    )


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2**31 - 1))
def test_incremental_window_equals_the_full_trajectory(steps, seed):
    spec = load_spec(TOY)
    rng = np.random.default_rng(seed)
    traj = {"x": rng.normal(size=(4, steps)), "y": rng.normal(size=(4, steps))}
    window = spec.window_buffer((4,))
    for t in range(steps):
        window.push({"x": traj["x"][:, t], "y": traj["y"][:, t], "unused": 0.0})
        expected = spec.reward({k: v[:, : t + 1] for k, v in traj.items()})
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
        window = spec.window_buffer((2,))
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
    first, other = load_spec(TOY).window_buffer(), load_spec(TOY).window_buffer()
    for window in (first, other):
        window.push({"x": 1.0, "y": 0.0})
    with pytest.raises(STLError, match="one spec"):
        score_windows([first, other])


def test_window_errors():
    window = load_spec(TOY).window_buffer((2,))
    with pytest.raises(STLError, match="empty"):
        window.reward()
    with pytest.raises(STLError, match=r"missing signal\(s\) 'y'.*given: x"):
        window.push({"x": [1.0, 2.0]})
    with pytest.raises(STLError, match="'x' has shape \\[3\\]"):
        window.push({"x": [1.0, 2.0, 3.0], "y": [0.0, 0.0]})


def _with(**changes):
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    for key, value in changes.items():
        if key.startswith("f0_"):
            data["formulas"][0][key[3:]] = value
        else:
            data[key] = value
    return data


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (_with(windw=3), r"unknown key\(s\) \['windw'\]"),
        ({k: v for k, v in TOY.items() if k != "window"}, "missing required key 'window'"),
        (_with(window=0), "'window' must be an integer >= 1"),
        (_with(window=2.5), "'window' must be an integer >= 1"),
        (_with(bias=float("nan")), "'bias' must be a finite number"),
        (_with(clip=-1), "'clip' must be positive"),
        (_with(team_share=1.5), r"'team_share' must be in \[0, 1\], got 1.5"),
        (_with(team_share="all"), "'team_share' must be a finite number"),
        (_with(credit="team"), r"'credit' must be one of \['own', 'difference'\], got 'team'"),
        (_with(credit="difference", team_share=0.5), "'credit: difference' replaces sharing"),
        (
            _with(credit="difference", formulas=TOY["formulas"][:1]),
            "'credit: difference' credits the task formulas, and the spec has none",
        ),
        (_with(constants={"c": float("inf")}), "constant 'c' must be finite"),
        (_with(formulas=[]), "'formulas' must be a non-empty list"),
        (_with(f0_role="safe"), r"formulas\[0\] 'safe': 'role' must be one of \['task', 'safety'\]"),
        (_with(f0_weight="heavy"), r"formulas\[0\] 'safe': 'weight' must be a finite number"),
        (_with(f0_colour="red"), r"formulas\[0\]: unknown key\(s\) \['colour'\]"),
        (
            _with(f0_paid="sometimes"),
            r"formulas\[0\] 'safe': 'paid' must be one of \['every_step', 'at_end', 'progress'\]",
        ),
        (_with(f0_paid="at_end"), r"formulas\[0\] 'safe': a safety formula is paid every_step"),
        (_with(f0_name="goal"), "duplicate formula name"),
        (_with(f0_formula="always (speed >= c)"), r"undeclared signal\(s\) \['speed'\]; the spec declares: x, y"),
        (_with(signals={"x": "", "c": ""}), "both as signals and as constants"),
        ({k: v for k, v in TOY.items() if k != "name"}, "missing required key 'name'"),
        ([1, 2], "takes a path or a mapping, got list"),
    ],
)
def test_bad_specs_name_the_key(data, fragment):
    with pytest.raises(STLError, match=fragment):
        load_spec(data)


def test_formula_errors_in_files_are_located(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(
        textwrap.dedent(
            """\
            name: bad
            window: 5
            signals: {x: ""}
            formulas:
              - name: ok
                role: task
                weight: 1
                formula: x >= 0
              - name: broken
                role: safety
                weight: 1
                formula: always[0, 3 (x >= 0)
            """
        )
    )
    with pytest.raises(STLSyntaxError) as info:
        load_spec(path)
    message = str(info.value)
    assert "formulas[1] 'broken'" in message
    assert "file line 12" in message
    assert (info.value.line, info.value.column) == (1, 13)


def test_unreadable_files(tmp_path):
    with pytest.raises(STLError, match="cannot read spec file"):
        load_spec(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("name: [unclosed\n")
    with pytest.raises(STLError, match="not valid YAML"):
        load_spec(tmp_path / "bad.yaml")
    with pytest.raises(FileNotFoundError, match="known: "):
        spec_path("carla")


def test_a_yaml_file_that_is_not_a_mapping(tmp_path):
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(STLError, match="a spec is a mapping"):
        load_spec(tmp_path / "list.yaml")


@pytest.mark.parametrize(
    ("shield", "fragment"),
    [
        ({"gamma": 0.0}, "must be positive"),
        ({"gamma": 1.5}, r"in \(0, 1\]"),
        ({"gama": 0.5}, r"keys \['cut_in_margin', 'gamma'\]"),
        ({"cut_in_margin": -1.0}, r"'shield.cut_in_margin' must be >= 0"),
        ({"cut_in_margin": "wide"}, "shield.cut_in_margin"),
    ],
)
def test_bad_shield_settings(shield, fragment):
    with pytest.raises(STLError, match=fragment):
        load_spec(_with(shield=shield))


def test_shield_settings_are_kept():
    assert load_spec(_with(shield={"gamma": 0.25})).shield == {"gamma": 0.25}
    assert load_spec(spec_path("traffic_jam")).shield == {"gamma": 0.5, "cut_in_margin": 5.0}


def test_team_share_mixes_each_reward_with_the_present_agents_mean():
    own = np.array([1.0, 2.0, 6.0, 100.0])
    present = np.array([True, True, True, False])
    assert load_spec(TOY).share(own, present) is own  # default 0: untouched
    half = load_spec(_with(team_share=0.5)).share(own, present)
    assert half[:3] == pytest.approx([0.5 * 1 + 0.5 * 3, 0.5 * 2 + 0.5 * 3, 0.5 * 6 + 0.5 * 3])  # mean of present: 3
    team = load_spec(_with(team_share=1.0)).share(own, present)
    assert team[:3] == pytest.approx([3.0, 3.0, 3.0])
    assert load_spec(_with(team_share=1.0)).share(own, np.zeros(4, dtype=bool)) is own  # nobody present


def test_a_formula_paid_at_end_is_left_out_of_the_step_reward_and_paid_by_end_reward():
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    data["formulas"][1].update(paid="at_end", weight=4.0, clip=3.0)
    spec, plain = load_spec(data), load_spec(TOY)
    assert [f.name for f in spec.at_end] == ["goal"]
    assert plain.at_end == ()
    assert spec["safe"].paid == "every_step"
    x = np.array([[9.0, 5.0, 3.0, 2.0, 4.0], [0.0, 0.0, 9.0, 9.0, 9.0]])
    y = np.array([[1.0, 1.0, 2.0, 3.0, -1.0], [5.0, 6.0, 7.0, 8.0, 9.0]])
    reward, robustness = spec.score({"x": x, "y": y})
    np.testing.assert_allclose(reward, [2.0 * 1 + 0.5, 2.0 * 1.5 + 0.5])  # safe only, plus the bias
    np.testing.assert_allclose(robustness["goal"], [1.0, -7.0])  # still evaluated, unclipped
    np.testing.assert_allclose(spec.end_reward(robustness), [4.0 * 1.0, 4.0 * -3.0])  # clipped to 3
    assert plain.end_reward(plain.robustness({"x": x, "y": y})) == 0.0


def test_a_formula_paid_as_progress_is_left_out_of_the_step_reward_and_gives_the_potential():
    data = {**TOY, "formulas": [dict(f) for f in TOY["formulas"]]}
    data["formulas"][1].update(paid="progress", weight=4.0, clip=3.0)
    spec = load_spec(data)
    assert [f.name for f in spec.progress] == ["goal"]
    assert spec.at_end == ()
    x, y = np.array([[3.0, 2.0, 4.0], [9.0, 9.0, 9.0]]), np.array([[2.0, 3.0, -1.0], [7.0, 8.0, 9.0]])
    reward, robustness = spec.score({"x": x, "y": y})
    np.testing.assert_allclose(reward, [2.0 * 1 + 0.5, 2.0 * 1.5 + 0.5])
    np.testing.assert_allclose(spec.potential(robustness), [4.0 * 1.0, 4.0 * -3.0])
    assert spec.end_reward(robustness) == 0.0


def test_task_spec_keeps_the_task_formulas_and_step_reward_is_the_reward_from_robustness():
    spec = load_spec(_with(credit="difference"))
    assert spec.credit == "difference"
    assert load_spec(TOY).credit == "own"
    task = spec.task_spec
    assert [f.name for f in task.formulas] == ["goal"]
    assert (task.bias, task.credit, task.team_share) == (0.0, "own", 0.0)
    signals = {"x": np.array([[2.0, 0.5, 3.0], [1.0, 1.0, 1.0]]), "y": np.array([[1.0, -1.0, 2.0], [3.0, 2.0, 1.0]])}
    reward, robustness = spec.score(signals)
    np.testing.assert_allclose(spec.step_reward(robustness), reward)  # bias 0.5 included
    np.testing.assert_allclose(task.step_reward(robustness), task.reward(signals))
    np.testing.assert_allclose(task.reward(signals), -0.5 * np.array([1.0, -1.0]))  # eventually (y <= 0): -min y
