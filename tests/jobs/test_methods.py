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
        "maddpg": Method("maddpg", "baseline", True),
        "stl_maddpg": Method("maddpg", "stl", True),
    } == METHODS
    assert set(methods.ALGORITHMS) == set(ALGORITHMS)  # the table knows every algorithm RLlib builds


@pytest.mark.parametrize(
    "name", ["stl_guided", "mappo", "maa2c", "mappo_noshield", "maddpg", "stl_maddpg", "maa2c-stl-shield"]
)
def test_a_name_round_trips(name):
    method = resolve_method(name)
    assert method.name == name
    assert resolve_method(method.cell) == method


def test_an_unknown_method_lists_the_known_ones():
    known = r"known: \['maa2c', 'maddpg', 'mappo', 'mappo_noshield', 'stl_guided', 'stl_maddpg'\]"
    with pytest.raises(ValueError, match=known):
        resolve_method("qmix")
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


def test_maddpg_takes_the_batch_and_learning_rate_flags_as_its_own(capsys):
    config = parse_args(["--method", "stl_maddpg", "--lr", "0.01", "--train-batch-size", "64"])
    assert (config.algorithm, config.reward, config.method) == ("maddpg", "stl", "stl_maddpg")
    assert config.maddpg == {"train_batch_size": 64, "actor_lr": 0.01, "critic_lr": 0.01}
    assert config.ppo == {}
    assert parse_args(["--method", "maddpg"]).maddpg == {}  # MADDPGSettings' defaults
    assert parse_args(["--method", "mappo"]).ppo == {"train_batch_size": 1024, "lr": 3e-4}
    with pytest.raises(SystemExit):
        parse_args(["--method", "maddpg", "--model", "gru"])
    assert "maddpg's actor and critic are MLPs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--method", "maddpg", "--lr", "-1"])
    assert "maddpg.actor_lr: must be positive" in capsys.readouterr().err
