"""stlmarl.rllib.quiet: the few Ray messages that say nothing to our users are dropped at their
loggers, every other record stays."""

from __future__ import annotations

import logging
import subprocess
import sys

import pytest

from stlmarl.rllib.quiet import DROPPED

BUILD_A_MODULE = """
import gymnasium as gym
import numpy as np
from stlmarl.rllib import ACTION_MASK, OBSERVATION, STATE, MaskedActorCritic
box = lambda n: gym.spaces.Box(-1, 1, (n,), np.float32)
space = gym.spaces.Dict({OBSERVATION: box(5), STATE: box(7), ACTION_MASK: box(4)})
MaskedActorCritic(observation_space=space, action_space=gym.spaces.Discrete(4))
print("built")
"""


def test_building_a_module_prints_no_deprecation_of_rllibs_own():
    """(A whole training's output is checked in tests/jobs/test_training_faults.py.)"""
    result = subprocess.run(
        [sys.executable, "-c", BUILD_A_MODULE], capture_output=True, text=True, timeout=300, check=True
    )
    assert "built" in result.stdout
    assert "RLModuleConfig" not in result.stdout + result.stderr


@pytest.mark.parametrize("logger_name", sorted(DROPPED))
def test_only_the_one_message_is_dropped_at_each_logger(caplog, logger_name):
    logger = logging.getLogger(logger_name)
    with caplog.at_level(logging.WARNING, logger=logger.name):
        logger.warning(f"some context: {DROPPED[logger_name]} and more")
        logger.warning("DeprecationWarning: `old_api` has been deprecated. Use `new_api` instead.")
        logger.error("a real error")
    assert [r.getMessage() for r in caplog.records] == [
        "DeprecationWarning: `old_api` has been deprecated. Use `new_api` instead.",
        "a real error",
    ]
