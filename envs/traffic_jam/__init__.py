"""Traffic-jam and Traffic-jam Expansion on highway-env (the paper's CARLA scenarios).

>>> from envs import traffic_jam
>>> env = traffic_jam.parallel_env(n_agents=3)            # PettingZoo ParallelEnv
>>> obs, infos = env.reset(seed=0)
>>> env6 = traffic_jam.expansion_parallel_env()            # 6 agents

For highway-env users the same scenario is registered with Gymnasium as ``traffic-jam-v0`` and
``traffic-jam-expansion-v0`` (highway-env's multi-agent convention: tuple actions and
observations). Configuration: :mod:`envs.traffic_jam.config`; scene, STL signals and
observations as pure numpy functions: :mod:`envs.traffic_jam.scene`.
"""

from __future__ import annotations

import gymnasium

from .config import DEFAULTS, EXPANSION, ConfigError
from .core import TrafficJamEnv
from .parallel import TrafficJamParallelEnv
from .scene import Snapshot, global_state, observations, stl_signals

SPEC = "traffic_jam"  # envs/specs/traffic_jam.yaml


def parallel_env(n_agents: int = 3, **config) -> TrafficJamParallelEnv:
    """Traffic-jam as a PettingZoo ParallelEnv; ``config`` keys: :data:`DEFAULTS`."""
    return TrafficJamParallelEnv(n_agents=n_agents, **config)


def expansion_parallel_env(**config) -> TrafficJamParallelEnv:
    """Traffic-jam Expansion: 6 agents, three start rows."""
    return TrafficJamParallelEnv(**{**EXPANSION, **config})


for _id, _kwargs in (("traffic-jam-v0", {}), ("traffic-jam-expansion-v0", {"config": dict(EXPANSION)})):
    if _id not in gymnasium.registry:
        gymnasium.register(_id, entry_point="envs.traffic_jam.core:TrafficJamEnv", kwargs=_kwargs)

__all__ = [
    "DEFAULTS",
    "EXPANSION",
    "SPEC",
    "ConfigError",
    "Snapshot",
    "TrafficJamEnv",
    "TrafficJamParallelEnv",
    "expansion_parallel_env",
    "global_state",
    "observations",
    "parallel_env",
    "stl_signals",
]
