"""The STL safety shield: barriers from the safety spec, a discrete-time CBF check of every
action on predicted states, CBF-QP corrections with OSQP, and an action mask that is never empty.

>>> shield = Shield(load_spec("envs/specs/traffic_jam.yaml"), TrafficJamModel(env.core.config))
>>> mask = shield.mask(env.snapshot())      # bool [n_agents, n_actions]
>>> shield.last                             # ShieldStats of that step

The shield is generic over a :class:`ScenarioModel`; it imports nothing from ``envs``.
"""

from .barriers import Barrier, extract_barriers
from .qp import CbfQp
from .shield import ScenarioModel, Shield, ShieldStats

__all__ = ["Barrier", "CbfQp", "ScenarioModel", "Shield", "ShieldStats", "extract_barriers"]
