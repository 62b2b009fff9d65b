"""stlmarl.rllib.quiet: RLlib's own RLModuleConfig deprecation message is dropped, nothing else."""

from __future__ import annotations

import logging
import subprocess
import sys

import stlmarl.rllib  # noqa: F401  (installs the filter)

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
    result = subprocess.run(
        [sys.executable, "-c", BUILD_A_MODULE], capture_output=True, text=True, timeout=300, check=True
    )
    assert "built" in result.stdout
    assert "RLModuleConfig" not in result.stdout + result.stderr


def test_other_deprecation_warnings_stay(caplog):
    logger = logging.getLogger("ray._common.deprecation")
    with caplog.at_level(logging.WARNING, logger=logger.name):
        logger.warning("DeprecationWarning: `RLModule(config=[RLModuleConfig object])` has been deprecated.")
        logger.warning("DeprecationWarning: `old_api` has been deprecated. Use `new_api` instead.")
    assert [r.getMessage() for r in caplog.records] == [
        "DeprecationWarning: `old_api` has been deprecated. Use `new_api` instead."
    ]
