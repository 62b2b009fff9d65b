"""Spec files: their loading, checking and the shipped ones."""

from __future__ import annotations

import re
import textwrap

import numpy as np
import pytest

from envs.scenarios import SCENARIOS, get_scenario
from envs.specs import SPEC_DIR, spec_path
from stlmarl.stl import STLError, STLSyntaxError, load_spec
from stlmarl.stl.reward import window_reward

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
    reward = window_reward(spec, signals)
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
        (_with(windw=3), "windw: unknown key; allowed: name, window, formulas, description, bias, clip, team_"),
        ({k: v for k, v in TOY.items() if k != "window"}, "window: missing (required)"),
        (_with(window=0), "window: must be >= 1, got 0"),
        (_with(window=2.5), "window: must be int, got 2.5"),
        (_with(bias=float("nan")), "bias: must be a finite number, got nan"),
        (_with(clip=-1), "clip: must be > 0, got -1"),
        (_with(team_share=1.5), "team_share: must be <= 1, got 1.5"),
        (_with(team_share="all"), "team_share: must be float, got 'all'"),
        (_with(credit="team"), "credit: must be one of 'own' or 'difference', got 'team'"),
        (_with(credit="difference", team_share=0.5), "credit: 'credit: difference' replaces sharing"),
        (
            _with(credit="difference", formulas=TOY["formulas"][:1]),
            "credit: 'credit: difference' credits the task formulas, and the spec has none",
        ),
        (_with(constants={"c": float("inf")}), "constants: constant 'c' must be finite, got inf"),
        (_with(constants=[1]), "constants: must be a mapping, got [1]"),
        (_with(formulas=[]), "formulas: must not be empty, got []"),
        (_with(formulas="x"), "formulas: must be a list, got 'x'"),
        (_with(f0_role="safe"), "formulas[0].role: must be one of 'task' or 'safety', got 'safe'"),
        (_with(f0_weight="heavy"), "formulas[0].weight: must be float, got 'heavy'"),
        (_with(f0_weight=True), "formulas[0].weight: must be float, got True"),
        (
            _with(f0_colour="red"),
            "formulas[0].colour: unknown key; allowed: name, formula, weight, role, clip, paid",
        ),
        (
            _with(f0_paid="sometimes"),
            "formulas[0].paid: must be one of 'every_step', 'at_end' or 'progress', got 'sometimes'",
        ),
        (_with(f0_paid="at_end"), "formulas[0].paid: 'safe': a safety formula is paid every_step"),
        (_with(f0_name="goal"), "formulas[1].name: duplicate formula name 'goal'"),
        (
            _with(f0_formula="always (speed >= c)"),
            "formulas[0].formula: 'safe' reads undeclared signal(s) ['speed']; the spec declares: x, y",
        ),
        (_with(signals={"x": "", "c": ""}), "signals: ['c'] declared both as signals and as constants"),
        ({k: v for k, v in TOY.items() if k != "name"}, "name: missing (required)"),
        ([1, 2], "takes a path or a mapping, got list"),
    ],
)
def test_bad_specs_name_the_key(data, fragment):
    with pytest.raises(STLError, match=re.escape(fragment)):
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


def test_every_bad_key_in_a_file_is_located_at_its_line_and_column(tmp_path):
    text = textwrap.dedent(
        """\
        name: bad
        window: 5
        signals: {x: ""}
        shield: {gamma: 2.0}
        formulas:
          - name: ok
            role: task
            weight: heavy
            formula: x >= 0
        """
    )
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(STLError, match=re.escape(f"{path}:4:17: shield.gamma: must be <= 1, got 2.0")):
        load_spec(path)
    path.write_text(text.replace("gamma: 2.0", "gamma: 0.5"))
    with pytest.raises(STLError, match=re.escape(f"{path}:8:13: formulas[0].weight: must be float, got 'heavy'")):
        load_spec(path)
    path.write_text(text.replace("gamma: 2.0", "gamma: 0.5").replace("weight: heavy", "weight: 1\n    colour: red"))
    with pytest.raises(STLError, match=re.escape(f"{path}:9:5: formulas[0].colour: unknown key; allowed: name")):
        load_spec(path)
    path.write_text(text.replace("gamma: 2.0", "gamma: 0.5") + "window: 6\n")  # YAML would keep the last
    with pytest.raises(STLError, match=re.escape(f"{path}:10:1: window: given twice")):
        load_spec(path)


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
        ({"gamma": 0.0}, "shield.gamma: must be > 0, got 0.0"),
        ({"gamma": 1.5}, "shield.gamma: must be <= 1, got 1.5"),
        ({"gama": 0.5}, "shield.gama: unknown key; allowed: gamma, cut_in_margin"),
        ({"cut_in_margin": -1.0}, "shield.cut_in_margin: must be >= 0, got -1.0"),
        ({"cut_in_margin": "wide"}, "shield.cut_in_margin: must be float, got 'wide'"),
    ],
)
def test_bad_shield_settings(shield, fragment):
    with pytest.raises(STLError, match=re.escape(fragment)):
        load_spec(_with(shield=shield))


def test_shield_settings_are_kept():
    assert load_spec(_with(shield={"gamma": 0.25})).shield == {"gamma": 0.25}
    assert load_spec(spec_path("traffic_jam")).shield == {"gamma": 0.5, "cut_in_margin": 5.0}
