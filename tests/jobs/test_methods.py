"""The paper's methods by name, and --method on jobs.train."""

from __future__ import annotations

import pytest

from jobs.train import parse_args
from stlmarl import methods
from stlmarl.methods import METHODS, resolve_method
from stlmarl.rllib import CONFIG_CLASSES


def test_one_vocabulary_of_algorithms_and_rewards():
    """RLlib's side builds exactly the platform's algorithms, each from its settings group, and
    the STL callback takes exactly its rewards."""
    from callbacks.stl import stl_callbacks
    from stlmarl.rllib.settings import SETTINGS

    assert set(CONFIG_CLASSES) == set(methods.ALGORITHMS)
    assert {a.settings for a in methods.ALGORITHMS.values()} == set(SETTINGS)
    for reward in methods.REWARDS:
        stl_callbacks("envs/specs/traffic_jam.yaml", reward=reward)
    with pytest.raises(ValueError, match="one of"):
        stl_callbacks("envs/specs/traffic_jam.yaml", reward="hand")
    assert {m.algorithm for m in METHODS.values()} == set(methods.ALGORITHMS)  # every algorithm has a paper row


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


def test_the_method_flag_names_the_cell_one_way():
    config = parse_args(["--method", "maa2c", "--seed", "2"])
    assert (config.algorithm, config.reward, config.shield, config.method) == ("maa2c", "baseline", True, "maa2c")
    cell = parse_args(["--method", "maa2c-stl-shield"])
    assert (cell.algorithm, cell.reward, cell.shield, cell.method) == ("maa2c", "stl", True, "maa2c-stl-shield")
    assert parse_args([]).method == "stl_guided"
    assert parse_args(["--method", "mappo_noshield"]).shield is False


@pytest.mark.parametrize("flag", [["--algorithm", "maa2c"], ["--reward", "baseline"], ["--shield", "off"]])
def test_the_factor_flags_are_gone_with_a_pointer_to_the_method(capsys, flag):
    with pytest.raises(SystemExit):
        parse_args(flag)
    assert f"{flag[0]} is gone: --method names the method" in capsys.readouterr().err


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
    assert "maddpg.actor_lr: must be > 0, got -1" in capsys.readouterr().err
