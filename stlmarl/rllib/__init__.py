"""Everything RLlib (Ray 2.61, new API stack) in one subpackage: when RLlib changes, only this
and ``callbacks`` change.

- :mod:`~stlmarl.rllib.env`: PettingZoo parallel env -> RLlib ``MultiAgentEnv`` with global state.
- :mod:`~stlmarl.rllib.batched_runner`: the batched sampler, an env runner stepping all its sub-envs
  as one batch (``sampler="batched"``, the default); its policy inference in numpy:
  :mod:`~stlmarl.rllib.numpy_policy`.
- :mod:`~stlmarl.rllib.shield_connector`: the shield's action mask as an env-to-module connector.
- :mod:`~stlmarl.rllib.lean`: MAPPO's and MAA2C's learner update with torch's multi-tensor kernels.
- :mod:`~stlmarl.rllib.mappo`: the masking actor / centralized-critic RLModule (MLP or GRU).
- :mod:`~stlmarl.rllib.a2c`: MAA2C on PPO's extension points (config, algorithm, learner).
- :mod:`~stlmarl.rllib.maddpg`, :mod:`~stlmarl.rllib.maddpg_module`, :mod:`~stlmarl.rllib.joint_replay`:
  MADDPG (its algorithm and learner, its actor and centralized critic, its replay of joint steps).
- :mod:`~stlmarl.rllib.algorithms`: ``PPOConfig`` builders and checkpoint restore.
- :mod:`~stlmarl.rllib.evaluation`: a checkpoint's greedy and sampled episodes on held-out seeds.
- :mod:`~stlmarl.rllib.results`: RLlib's result dicts as the platform's metric names.
- :mod:`~stlmarl.rllib.quiet`: Ray's messages that say nothing to a user, dropped at their source.
- :mod:`~stlmarl.rllib.settings`: hyper-parameters, model and sampler names, importable without RLlib.

The names below load their submodule on first use (PEP 562), so that ``import stlmarl.rllib`` (or
``stlmarl.rllib.settings``) costs no Ray or torch import: a job's command line is checked first.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import quiet  # noqa: F401  (first: RLlib's own deprecation message, dropped)
from .settings import MODELS, PPOSettings

if TYPE_CHECKING:
    from .a2c import A2C, A2CConfig, A2CTorchLearner
    from .algorithms import CONFIG_CLASSES, SHARED_POLICY, algorithm_config, mappo_config, restore
    from .env import OBSERVATION, STATE, ParallelEnvAdapter, register_scenario_env
    from .mappo import MaskedActorCritic
    from .shield_connector import ACTION_MASK, ShieldConnector

#: exported name -> the submodule that defines it (imported on first access); the builder
#: ``shield_connector`` is reached as ``stlmarl.rllib.shield_connector.shield_connector`` (the
#: package attribute of that name is its submodule)
_LAZY = {
    "A2C": "a2c",
    "A2CConfig": "a2c",
    "A2CTorchLearner": "a2c",
    "CONFIG_CLASSES": "algorithms",
    "algorithm_config": "algorithms",
    "SHARED_POLICY": "algorithms",
    "mappo_config": "algorithms",
    "restore": "algorithms",
    "OBSERVATION": "env",
    "STATE": "env",
    "ParallelEnvAdapter": "env",
    "register_scenario_env": "env",
    "MaskedActorCritic": "mappo",
    "ACTION_MASK": "shield_connector",
    "ShieldConnector": "shield_connector",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "A2C",
    "ACTION_MASK",
    "CONFIG_CLASSES",
    "MODELS",
    "OBSERVATION",
    "SHARED_POLICY",
    "STATE",
    "A2CConfig",
    "A2CTorchLearner",
    "MaskedActorCritic",
    "PPOSettings",
    "ParallelEnvAdapter",
    "ShieldConnector",
    "algorithm_config",
    "mappo_config",
    "register_scenario_env",
    "restore",
]
