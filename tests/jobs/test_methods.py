"""The paper's methods by name, and --method on jobs.train."""

from __future__ import annotations

import pytest

from jobs.train import parse_args
from stlmarl import methods
from stlmarl.methods import METHODS, Method, resolve_method
from stlmarl.rllib import ALGORITHMS


def test_the_paper_rows_are_their_cells():
    assert {
        "stl_guided": Method("mappo", "stl", True),
        "mappo": Method("mappo", "baseline", True),
        "maa2c": Method("maa2c", "baseline", True),
        "mappo_noshield": Method("mappo", "baseline", False),
    } == METHODS
    assert set(methods.ALGORITHMS) == set(ALGORITHMS)  # the table knows every algorithm RLlib builds


@pytest.mark.parametrize("name", ["stl_guided", "mappo", "maa2c", "mappo_noshield", "maa2c-stl-shield"])
def test_a_name_round_trips(name):
    method = resolve_method(name)
    assert method.name == name
    assert resolve_method(method.cell) == method


def test_an_unknown_method_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"known: \['maa2c', 'mappo', 'mappo_noshield', 'stl_guided'\]"):
        resolve_method("maddpg")
    with pytest.raises(ValueError, match="cell"):
        resolve_method("mappo-hand-shield")


def test_method_and_flags_both_work():
    config = parse_args(["--method", "maa2c", "--seed", "2"])
    assert (config.algorithm, config.reward, config.shield, config.method) == ("maa2c", "baseline", True, "maa2c")
    flags = parse_args(["--algorithm", "maa2c", "--reward", "baseline"])
    assert flags.method == "maa2c"
    assert parse_args([]).method == "stl_guided"
    assert parse_args(["--method", "mappo_noshield", "--shield", "off"]).shield is False  # agreeing flags are fine


def test_a_flag_that_contradicts_the_method_is_refused(capsys):
    with pytest.raises(SystemExit):
        parse_args(["--method", "maa2c", "--reward", "stl"])
    assert "--method maa2c is maa2c-baseline-shield: it conflicts with --reward stl" in capsys.readouterr().err
