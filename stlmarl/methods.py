"""The paper's methods by name: cells of the factor table reward x shield x algorithm.

The paper's Traffic-jam and Traffic-jam Expansion tables (its "CARLA Testbed" section, Tables
"Mean episode return and safety rate in Traffic-jam" and "... Traffic-jam Expansion") compare
four rows, its MPE table two (on MADDPG); each name below reproduces one:

=================  =========  =================  ======  ==========================================
name               algorithm  reward             shield  paper row
=================  =========  =================  ======  ==========================================
``stl_guided``     mappo      stl                on      "STL-guided MARL" (its Alg. 1 on MAPPO)
``mappo``          mappo      baseline (hand)    on      "MAPPO"
``maa2c``          maa2c      baseline (hand)    on      "MAA2C"
``mappo_noshield`` mappo      baseline (hand)    off     "MAPPO w/o STL safety shield"
``maddpg``         maddpg     baseline (hand)    on      "MADDPG" (its MPE table)
``stl_maddpg``     maddpg     stl                on      "STL-guided MARL" on MADDPG (its MPE table)
=================  =========  =================  ======  ==========================================

Any other cell goes by its three factors, ``<algorithm>-<reward>-<shield|noshield>`` (for
instance ``maa2c-stl-shield``, the STL-guided method on MAA2C). Every method gets the same budget,
network, PPO/A2C settings and evaluation (``jobs.train``'s defaults). A run names its method one
way, ``jobs.train --method`` (a paper name or a cell).

:data:`ALGORITHMS` and :data:`REWARDS` are the platform's one vocabulary of both; each algorithm
says which settings it takes (a run's ``ppo`` or ``maddpg`` group: ``stlmarl.rllib.settings``)
and whether the batched sampler runs it. Its RLlib config is built by
``stlmarl.rllib.algorithms.algorithm_config``, one builder per name.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Algorithm:
    """One of the platform's algorithms: ``settings`` names its settings group (``ppo``:
    ``PPOSettings``, ``maddpg``: ``MADDPGSettings``; a run config's field and an experiment
    file's key), ``batched``: whether the batched sampler runs it (its modules are stateless)."""

    name: str
    settings: str
    batched: bool
    title: str


ALGORITHMS: dict[str, Algorithm] = {
    "mappo": Algorithm("mappo", "ppo", True, "MAPPO: RLlib's PPO, masking actor, centralized critic"),
    "maa2c": Algorithm("maa2c", "ppo", True, "MAA2C: one A2C step per batch, on PPO's extension points"),
    "maddpg": Algorithm("maddpg", "maddpg", True, "MADDPG: Gumbel-softmax actors, a critic per agent"),
}
#: the rewards a method trains on: ``stl`` (the spec's STL reward) or ``baseline`` (the env's hand reward)
REWARDS = ("stl", "baseline")


@dataclass(frozen=True)
class Method:
    """One cell of the factor table."""

    algorithm: str
    reward: str
    shield: bool

    @property
    def cell(self) -> str:
        """The cell's name by its factors: ``<algorithm>-<reward>-<shield|noshield>``."""
        return f"{self.algorithm}-{self.reward}-{'shield' if self.shield else 'noshield'}"

    @property
    def name(self) -> str:
        """The paper's name for this cell if it has one (:data:`METHODS`), else :attr:`cell`."""
        return next((name for name, method in METHODS.items() if method == self), self.cell)


METHODS: dict[str, Method] = {
    "stl_guided": Method("mappo", "stl", True),
    "mappo": Method("mappo", "baseline", True),
    "maa2c": Method("maa2c", "baseline", True),
    "mappo_noshield": Method("mappo", "baseline", False),
    "maddpg": Method("maddpg", "baseline", True),
    "stl_maddpg": Method("maddpg", "stl", True),
}


def resolve_method(name: str) -> Method:
    """The method of a paper name (:data:`METHODS`) or of a cell name
    (``<algorithm>-<reward>-<shield|noshield>``); a ValueError lists both kinds."""
    if name in METHODS:
        return METHODS[name]
    parts = name.split("-")
    if len(parts) == 3 and parts[0] in ALGORITHMS and parts[1] in REWARDS and parts[2] in ("shield", "noshield"):
        return Method(parts[0], parts[1], parts[2] == "shield")
    raise ValueError(
        f"method: unknown {name!r}; known: {sorted(METHODS)}, or a cell <algorithm>-<reward>-<shield|noshield> "
        f"with algorithm in {list(ALGORITHMS)} and reward in {list(REWARDS)}"
    )
