"""Traffic-jam and Traffic-jam Expansion on highway-env (the paper's CARLA scenarios).

>>> from envs import traffic_jam
>>> env = traffic_jam.parallel_env(n_agents=3)            # PettingZoo ParallelEnv
>>> obs, infos = env.reset(seed=0)
>>> env6 = traffic_jam.expansion_parallel_env()            # 6 agents
>>> safe = traffic_jam.parallel_env(shield=True)          # observations with an action_mask

``backend="compiled"`` (the default) steps the scene with :mod:`envs.traffic_jam.engine`;
``backend="highway"`` with highway-env's own objects (the reference; same episodes).
For highway-env users the same scenario is registered with Gymnasium as ``traffic-jam-v0`` and
``traffic-jam-expansion-v0`` (highway-env's multi-agent convention: tuple actions and
observations). Configuration: :mod:`envs.traffic_jam.config`; scene, STL signals and
observations as pure numpy functions: :mod:`envs.traffic_jam.scene`.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium

from envs.shielded import ShieldedParallelEnv
from envs.specs import spec_path

from .config import DEFAULTS, EXPANSION, ConfigError
from .core import TrafficJamEnv
from .parallel import TrafficJamParallelEnv
from .scene import Snapshot, global_state, observations, stl_signals

SPEC = "traffic_jam"  # envs/specs/traffic_jam.yaml


def parallel_env(
    n_agents: int = 3,
    *,
    shield: bool = False,
    shield_correction: bool = False,
    shield_spec: str | Path | None = None,
    spec: str | Path | None = None,
    **config,
) -> TrafficJamParallelEnv | ShieldedParallelEnv:
    """Traffic-jam as a PettingZoo ParallelEnv; ``config`` keys: :data:`DEFAULTS`.

    ``shield=True`` adds the STL safety shield (:class:`ShieldedParallelEnv`: observations with
    an ``action_mask``), built from the STL spec file ``spec`` (default
    ``envs/specs/traffic_jam.yaml``; the env itself reads no constant of it) or ``shield_spec``;
    ``shield_correction`` turns on its CBF-QP control corrections.
    """
    env = TrafficJamParallelEnv(n_agents=n_agents, **config)
    if not shield:
        return env
    return ShieldedParallelEnv(env, shield_spec or spec or spec_path(SPEC), correction=shield_correction)


def expansion_parallel_env(**config) -> TrafficJamParallelEnv | ShieldedParallelEnv:
    """Traffic-jam Expansion: 6 agents, three start rows (same keywords as :func:`parallel_env`)."""
    return parallel_env(**{**EXPANSION, **config})


for _id, _kwargs in (("traffic-jam-v0", {}), ("traffic-jam-expansion-v0", {"config": dict(EXPANSION)})):
    if _id not in gymnasium.registry:
        gymnasium.register(_id, entry_point="envs.traffic_jam.core:TrafficJamEnv", kwargs=_kwargs)

__all__ = [
    "DEFAULTS",
    "EXPANSION",
    "SPEC",
    "ConfigError",
    "ShieldedParallelEnv",
    "Snapshot",
    "TrafficJamEnv",
    "TrafficJamParallelEnv",
    "expansion_parallel_env",
    "global_state",
    "observations",
    "parallel_env",
    "stl_signals",
]
