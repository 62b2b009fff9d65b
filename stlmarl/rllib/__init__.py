"""Everything RLlib (Ray 2.61, new API stack) in one subpackage: when RLlib changes, only this
and ``callbacks`` change.

- :mod:`~stlmarl.rllib.env`: PettingZoo parallel env -> RLlib ``MultiAgentEnv`` with global state.
- :mod:`~stlmarl.rllib.shield_connector`: the shield's action mask as an env-to-module connector.
- :mod:`~stlmarl.rllib.mappo`: the masking actor / centralized-critic RLModule.
- :mod:`~stlmarl.rllib.algorithms`: ``PPOConfig`` builders and checkpoint restore.
"""

from .algorithms import SHARED_POLICY, PPOSettings, mappo_config, restore
from .env import OBSERVATION, STATE, ParallelEnvAdapter, register_scenario_env
from .mappo import MaskedActorCritic
from .shield_connector import ACTION_MASK, ShieldConnector, shield_connector

__all__ = [
    "ACTION_MASK",
    "OBSERVATION",
    "SHARED_POLICY",
    "STATE",
    "MaskedActorCritic",
    "PPOSettings",
    "ParallelEnvAdapter",
    "ShieldConnector",
    "mappo_config",
    "register_scenario_env",
    "restore",
    "shield_connector",
]
