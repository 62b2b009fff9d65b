"""The platform's scenarios by name: how to build each env and which STL spec scores it.

>>> from envs.scenarios import get_scenario
>>> scenario = get_scenario("traffic_jam")
>>> env = scenario.make_env(n_agents=3)        # unshielded PettingZoo ParallelEnv
>>> scenario.spec_path                           # envs/specs/traffic_jam.yaml
>>> get_scenario("my_corridor:SCENARIO")         # a user's: a Scenario in an importable module

A scenario env is a PettingZoo ``ParallelEnv`` with ``state()`` (the critic's global state) and
infos carrying ``stl_signals`` (name -> value, per agent and step); optionally ``horizon`` (on
the env or its ``unwrapped``), the env steps of a whole episode
(:func:`stlmarl.metrics.episode_horizon`). A shieldable one also has ``snapshot()`` and
``scenario_model()`` (the :class:`stlmarl.shield.ScenarioModel` that predicts from a snapshot).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from envs.specs import spec_path

if TYPE_CHECKING:
    from pettingzoo import ParallelEnv


@dataclass(frozen=True)
class EpisodeMetric:
    """One of a scenario's own episode metrics, beside the ones every scenario has (STL return,
    safety rate, the shield's counts; :meth:`stlmarl.metrics.EpisodeScore.summary`).

    ``name`` is its key in an episode's summary, logged as ``train/<name>``, ``eval/<name>`` and
    ``eval_stochastic/<name>``; ``label`` says what it measures (plots), ``column`` is its name in
    tables and the progress line. With ``flag`` it is the share of agents whose info carried
    ``flag`` true at their last step (the scorer reads it, :class:`stlmarl.metrics.EpisodeScore`'s
    ``flags``); without, the scorer computes it (``arrival_rate``: from the ``arrived`` info)."""

    name: str
    label: str
    column: str
    flag: str | None = None

    def logged(self, prefix: str = "train") -> str:
        """Its name in a run's metrics: ``train/<name>``, ``eval/<name>``, ``eval_stochastic/<name>``."""
        return f"{prefix}/{self.name}"


#: Traffic-jam's: the share of agents that reach their destinations
ARRIVALS = (EpisodeMetric("arrival_rate", "arrival rate (arrivals / agents)", "arrival rate"),)
#: the two-stage MPE tasks': each stage's share of agents at the episode's end
STAGES = (
    EpisodeMetric(
        "visited_first", "first stage visited (share of agents at the end)", "visited first", "visited_first"
    ),
    EpisodeMetric(
        "covered_second",
        "second stage covered, first visited (share of agents at the end)",
        "covered second",
        "covered_second",
    ),
)


@dataclass(frozen=True)
class Scenario:
    """A named scenario: ``make_env(**config)`` builds it; ``spec`` is its STL spec file, a
    shipped spec's name (``envs/specs/<spec>.yaml``) or a path ending in ``.yaml``; ``shieldable``:
    its env has ``snapshot()`` and ``scenario_model()``, so that the shield can guard it;
    ``env_steps`` is its default training budget (env steps; the one its learning claim holds at);
    ``metrics`` are its own episode metrics (:class:`EpisodeMetric`): what it adds to every
    scenario's, declared here once for the scorer, the logs, the plots, the progress line and
    the report. The last one is its headline (the progress line's, the learning curves')."""

    name: str
    make_env: Callable[..., ParallelEnv]
    spec: str
    shieldable: bool = True
    env_steps: int = 300_000
    metrics: tuple[EpisodeMetric, ...] = ()

    @property
    def spec_path(self) -> Path:
        path = Path(self.spec)
        return path if path.suffix in {".yaml", ".yml"} else spec_path(self.spec)

    @property
    def flags(self) -> tuple[str, ...]:
        """The info flags its metrics read (:attr:`EpisodeMetric.flag`), for the scorer."""
        return tuple(m.flag for m in self.metrics if m.flag)


# each env module is imported when its first env is built: naming the scenarios (a job's command
# line) costs no highway-env, mpe2 or numba import


def _traffic_jam(**config) -> ParallelEnv:
    from envs import traffic_jam

    return traffic_jam.parallel_env(**config)


def _traffic_jam_expansion(**config) -> ParallelEnv:
    from envs import traffic_jam

    return traffic_jam.expansion_parallel_env(**config)


def _simple_coordination2(**config) -> ParallelEnv:
    from envs.mpe import simple_coordination2

    return simple_coordination2.parallel_env(**config)


def _simple_spread2(**config) -> ParallelEnv:
    from envs.mpe import simple_spread2

    return simple_spread2.parallel_env(**config)


SCENARIOS: dict[str, Scenario] = {
    "traffic_jam": Scenario("traffic_jam", _traffic_jam, "traffic_jam", metrics=ARRIVALS),
    "traffic_jam_expansion": Scenario(
        "traffic_jam_expansion", _traffic_jam_expansion, "traffic_jam", env_steps=600_000, metrics=ARRIVALS
    ),
    # the paper's MPE budget: 30,000 episodes of 25 steps
    "simple_coordination2": Scenario(
        "simple_coordination2", _simple_coordination2, "simple_coordination2", env_steps=750_000, metrics=STAGES
    ),
    "simple_spread2": Scenario("simple_spread2", _simple_spread2, "simple_spread2", env_steps=750_000, metrics=STAGES),
}


def scenario_metrics(name: str) -> tuple[EpisodeMetric, ...]:
    """The episode metrics of scenario ``name``; none for a name that no longer resolves (a run
    of a user's scenario that is not importable here, read back by a report)."""
    try:
        return get_scenario(name).metrics
    except ScenarioError:
        return ()


class ScenarioError(KeyError):
    """A scenario name that names none: the message lists the known ones, or says why a user's
    ``module:attribute`` does not resolve."""

    def __str__(self) -> str:
        return str(self.args[0])


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``: a built-in one (:data:`SCENARIOS`), or a user's, named
    ``module:attribute``: a :class:`Scenario` object in a module Python can import (from the
    working directory, or an installed package; the env runners import it too). An unknown
    name is a :class:`ScenarioError` that lists the known ones."""
    if name in SCENARIOS:
        return SCENARIOS[name]
    if ":" not in name:
        raise ScenarioError(
            f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}, or module:attribute for your own"
        )
    module_name, _, attribute = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ScenarioError(
            f"scenario {name!r}: cannot import module {module_name!r} ({exc}); a user's scenario is "
            "module:attribute, the module importable from the working directory or installed"
        ) from None
    scenario = getattr(module, attribute, None)
    if not isinstance(scenario, Scenario):
        found = sorted(k for k, v in vars(module).items() if isinstance(v, Scenario))
        what = "has no" if scenario is None else f"has {type(scenario).__name__}, not a Scenario, as"
        raise ScenarioError(
            f"scenario {name!r}: module {module_name!r} {what} {attribute!r}; its Scenario objects: "
            f"{', '.join(found) or 'none'}"
        )
    return scenario
