"""The algorithms' settings own their defaults, their checks and how they reach RLlib's config."""

from __future__ import annotations

import dataclasses
import re

import pytest

from stlmarl.checks import InputError, check, check_field
from stlmarl.rllib.algorithms import maddpg_config
from stlmarl.rllib.maddpg import MADDPGConfig
from stlmarl.rllib.settings import MADDPGSettings, PPOSettings


def test_maddpgs_defaults_are_its_settings_and_every_setting_reaches_the_config():
    config = MADDPGConfig()
    for key, value in MADDPGSettings().training_kwargs().items():
        assert getattr(config, key) == value, key
    changed = MADDPGSettings(
        **{
            f.name: 2 * v
            for f in dataclasses.fields(MADDPGSettings)
            if type(v := f.default) in (int, float) and f.name not in ("gamma", "tau")
        },
        gamma=0.5,
        tau=0.5,
    )
    names = {f.name for f in dataclasses.fields(MADDPGSettings)} - {"model", "rollout_fragment_length"}
    assert set(changed.training_kwargs()) == names - {"train_batch_size"} | {"train_batch_size_per_learner"}
    built = maddpg_config(env="x", env_config={}, agents=["a", "b"], callbacks=None, settings=changed)
    for key, value in changed.training_kwargs().items():
        assert getattr(built, key) == value, key
    assert built.rollout_fragment_length == changed.rollout_fragment_length


@pytest.mark.parametrize(
    ("cls", "values", "message"),
    [
        (PPOSettings, {"lr": 0}, "ppo.lr: must be > 0, got 0"),
        (PPOSettings, {"num_epochs": True}, "ppo.num_epochs: must be int, got True"),
        (PPOSettings, {"gamma": 1.01}, "ppo.gamma: must be <= 1, got 1.01"),
        (PPOSettings, {"rollout_fragment_length": "auto"}, None),
        (PPOSettings, {"lr": 1}, None),  # an int is a float
        (MADDPGSettings, {"learning_starts": -1}, "ppo.learning_starts: must be >= 0, got -1"),
        (MADDPGSettings, {"polyak": 0.1}, "ppo.polyak: unknown key; allowed: actor_lr"),
    ],
)
def test_a_bad_setting_is_named_with_its_rule(cls, values, message):
    if message is None:
        check(cls, values, "ppo")
        return
    with pytest.raises(InputError, match=re.escape(message)):
        check(cls, values, "ppo")


def test_one_field_is_checked_as_the_whole_settings_check_it():
    assert check_field(PPOSettings, "lr", 1, "ppo") == 1.0
    with pytest.raises(InputError, match=re.escape("ppo.clip_param: must be > 0, got -0.2")):
        check_field(PPOSettings, "clip_param", -0.2, "ppo")
