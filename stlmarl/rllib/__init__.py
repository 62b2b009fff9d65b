"""Everything RLlib (Ray 2.61, new API stack) in one subpackage: when RLlib changes, only this
and ``callbacks`` change.

- :mod:`~stlmarl.rllib.env`: PettingZoo parallel env -> RLlib ``MultiAgentEnv`` with global state.
- :mod:`~stlmarl.rllib.shield_connector`: the shield's action mask as an env-to-module connector.
- :mod:`~stlmarl.rllib.mappo`: the masking actor / centralized-critic RLModule (MLP or GRU).
- :mod:`~stlmarl.rllib.a2c`: MAA2C on PPO's extension points (config, algorithm, learner).
- :mod:`~stlmarl.rllib.algorithms`: ``PPOConfig`` builders and checkpoint restore.
"""

from . import quiet  # noqa: F401  (first: RLlib's own deprecation message, dropped)
from .a2c import A2C, A2CConfig, A2CTorchLearner
from .algorithms import ALGORITHMS, SHARED_POLICY, PPOSettings, mappo_config, restore
from .env import OBSERVATION, STATE, ParallelEnvAdapter, register_scenario_env
from .mappo import MODELS, MaskedActorCritic
from .shield_connector import ACTION_MASK, ShieldConnector, shield_connector

__all__ = [
    "A2C",
    "ACTION_MASK",
    "ALGORITHMS",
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
    "mappo_config",
    "register_scenario_env",
    "restore",
    "shield_connector",
]
