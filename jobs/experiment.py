"""Experiments as files: a scenario, its methods, seeds and budget in YAML; the trainings they stand for.

How to check one (it prints the trainings, one line each, and runs none of them)::

    python -m jobs.experiment experiments/traffic_jam.yaml

The file (``experiments/*.yaml``; every key but ``scenario``, ``methods`` and ``seeds`` optional)::

    name: traffic_jam            # the sweep's name; default: the file's stem
    scenario: traffic_jam        # a name in envs.scenarios.SCENARIOS, or module:attribute (your own)
    spec: my_spec.yaml           # a user's STL spec file (relative to this file); default: the scenario's
    methods: [stl_guided, mappo, maa2c, mappo_noshield]   # paper names or cells (stlmarl.methods)
    seeds: [0, 1, 2]
    env_steps: 300000            # the budget of every training; default: the scenario's
    eval_episodes: 20            # greedy (and as many sampled) held-out episodes after each training
    train: {envs_per_runner: 8}  # overrides of jobs.run_config.TrainConfig (not those set above)
                                 # (env_runners / envs_per_runner: instead of CELL_LAYOUT)
    ppo: {lr: 0.0003}            # overrides of stlmarl.rllib.PPOSettings (mappo, maa2c cells)
    maddpg: {tau: 0.02}          # overrides of stlmarl.rllib.settings.MADDPGSettings (maddpg cells)
    variants:                    # named variants of a method, each reported as a method of its own
      stl_bias0: {method: stl_guided, spec: specs/traffic_jam_bias0.yaml}  # spec: relative to this file
      stl_low_lr: {method: stl_guided, ppo: {lr: 0.0001}}                 # ppo / maddpg: over the above

A bad file fails with :class:`ExperimentError`: the file, line and column of the offending key and
what is allowed there. One training is one :class:`jobs.run_config.TrainConfig` (:meth:`Experiment.cells`):
every method with every seed, methods outermost.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import Field
from pydantic.dataclasses import dataclass as pdataclass

from envs.scenarios import ScenarioError, get_scenario
from jobs.run_config import TrainConfig
from stlmarl.checks import (
    STRICT,
    InputError,
    Name,
    NonNegativeInt,
    PositiveInt,
    YamlFile,
    check,
    check_field,
    key_path,
)
from stlmarl.methods import ALGORITHMS, METHODS, Method, resolve_method
from stlmarl.rllib import PPOSettings
from stlmarl.rllib.settings import MADDPGSettings
from stlmarl.stl import STLError, load_spec

#: TrainConfig fields an experiment sets itself (a ``train:`` override of them is an error)
OWN_FIELDS = (
    "scenario",
    "algorithm",
    "reward",
    "shield",
    "seed",
    "env_steps",
    "eval_episodes",
    "spec",
    "ppo",
    "maddpg",
    "variant",
)


class ExperimentError(InputError):
    """A bad experiment file: ``where`` is ``file:line:column`` (1-based) of the key at fault."""


@pdataclass(config=STRICT, kw_only=True)
class ExperimentFile:
    """What an experiment file holds (the schema :func:`load_experiment` checks; the module's
    doc says what each key means)."""

    name: Name | None = None
    scenario: Name
    spec: Name | None = None
    methods: Annotated[list[Name], Field(min_length=1)]
    seeds: Annotated[list[NonNegativeInt], Field(min_length=1)]
    env_steps: PositiveInt | None = None
    eval_episodes: NonNegativeInt | None = None
    variants: dict | None = None  # name -> VariantEntry
    train: dict | None = None
    ppo: dict | None = None
    maddpg: dict | None = None


@pdataclass(config=STRICT, kw_only=True)
class VariantEntry:
    """One of an experiment file's ``variants``: a method with its own spec file or settings,
    reported as a method of its own (its name)."""

    method: Name
    spec: Name | None = None  # relative to the experiment file; default: the experiment's
    ppo: dict | None = None  # over the experiment's ppo
    maddpg: dict | None = None


@dataclass(frozen=True)
class Variant:
    """A named variant of a method (:class:`VariantEntry`, checked)."""

    name: str
    method: Method
    spec: str = ""  # "" = the experiment's
    ppo: dict = dataclasses.field(default_factory=dict)
    maddpg: dict = dataclasses.field(default_factory=dict)


#: how a sweep lays out each training unless the file's ``train:`` sets ``env_runners`` or
#: ``envs_per_runner``: one process that samples its envs itself and learns, on one CPU, with as
#: many envs as ``jobs.train``'s default (2 env runners x 8 envs = 16: the same envs, batch and
#: rollout fragments), the trainings side by side, as many as the node has CPUs. When a sweep has
#: more trainings than CPUs that is the faster layout: no env-runner actors to start (5-10 s a
#: training), no weights to sync, no core idle while the learner updates
#: (the quick reproduction's sweep at 20,000 env steps: 164 s against 246 s with 2 remote
#: runners per training, run back to back on 2 cores).
CELL_LAYOUT = {"env_runners": 0, "envs_per_runner": TrainConfig().envs}


@dataclass(frozen=True)
class Experiment:
    """A scenario's methods x seeds at one budget (the parsed file; :func:`load_experiment`)."""

    name: str
    scenario: str
    methods: tuple[Method, ...]
    seeds: tuple[int, ...]
    spec: str = ""  # a user's spec file ("" = the scenario's)
    env_steps: int | None = None  # None: the scenario's budget
    eval_episodes: int = TrainConfig.eval_episodes
    train: dict = dataclasses.field(default_factory=dict)
    ppo: dict = dataclasses.field(default_factory=dict)  # PPOSettings fields, for mappo and maa2c cells
    maddpg: dict = dataclasses.field(default_factory=dict)  # MADDPGSettings fields, for maddpg cells
    variants: tuple[Variant, ...] = ()

    def cells(self) -> list[TrainConfig]:
        """One training per (method, seed), methods outermost, then per (variant, seed); laid
        out as :data:`CELL_LAYOUT` unless ``train`` sets the layout."""
        plain = [Variant("", method) for method in self.methods]
        return [self._cell(variant, seed) for variant in (*plain, *self.variants) for seed in self.seeds]

    def _cell(self, variant: Variant, seed: int) -> TrainConfig:
        layout = {} if self.train.keys() & CELL_LAYOUT.keys() else CELL_LAYOUT
        method, group = variant.method, ALGORITHMS[variant.method.algorithm].settings
        return TrainConfig(
            **layout,
            **self.train,
            scenario=self.scenario,
            algorithm=method.algorithm,
            reward=method.reward,
            shield=method.shield,
            seed=seed,
            env_steps=self.env_steps or get_scenario(self.scenario).env_steps,
            eval_episodes=self.eval_episodes,
            spec=variant.spec or self.spec,
            ppo={**self.ppo, **variant.ppo} if group == "ppo" else {},
            maddpg={**self.maddpg, **variant.maddpg} if group == "maddpg" else {},
            variant=variant.name,
        )


def load_experiment(path: str | Path) -> Experiment:
    """Parse and check the experiment file ``path`` (:class:`ExperimentError` names the key and
    where it is)."""
    path = Path(path)
    try:
        return _load(YamlFile.read(path))
    except InputError as exc:
        raise ExperimentError(exc.key, exc.message, exc.where or str(path)) from None


def _load(file: YamlFile) -> Experiment:
    def fail(at: tuple[str | int, ...], message: str, *, key: bool = False) -> typing.NoReturn:
        raise InputError(key_path(*at), message, file.where(at, key=key))

    top = check(ExperimentFile, file.data if file.data is not None else {}, source=file)
    try:
        get_scenario(top.scenario)
    except ScenarioError as exc:
        fail(("scenario",), str(exc))

    def spec_file(name: str | None, at: tuple[str | int, ...]) -> str:
        if name is None:
            return ""
        path = Path(name) if Path(name).is_absolute() else file.path.parent / name
        try:
            load_spec(path)
        except STLError as exc:
            fail(at, str(exc))
        return str(path)

    spec = spec_file(top.spec, ("spec",))
    methods: list[Method] = []
    for i, name in enumerate(top.methods):
        try:
            method = resolve_method(name)
        except ValueError as exc:
            fail(("methods", i), str(exc).removeprefix("method: "))
        if method in methods:
            fail(
                ("methods", i),
                f"{name!r} is the cell {method.cell}, already listed as {top.methods[methods.index(method)]!r}",
            )
        methods.append(method)
    for i, seed in enumerate(top.seeds):
        if seed in top.seeds[:i]:
            fail(("seeds", i), f"{seed} is listed twice")

    def settings(values: dict | None, cls: type, at: tuple[str, ...], exclude: tuple[str, ...] = ()) -> dict:
        allowed = [f.name for f in dataclasses.fields(cls) if f.name not in exclude]
        out = {}
        for name, value in (values or {}).items():
            if name not in allowed:
                fail((*at, name), f"not a setting here; allowed: {', '.join(allowed)}", key=True)
            out[name] = check_field(cls, name, value, key_path(*at), source=file, at=at)
        return out

    overrides = {
        "train": settings(top.train, TrainConfig, ("train",), OWN_FIELDS),
        "ppo": settings(top.ppo, PPOSettings, ("ppo",)),
        "maddpg": settings(top.maddpg, MADDPGSettings, ("maddpg",)),
    }
    variants = []
    for name, entry in (top.variants or {}).items():
        at = ("variants", name)
        item = check(VariantEntry, entry if entry is not None else {}, key_path(*at), source=file, at=at)
        if name in METHODS or name in {m.name for m in methods}:
            fail(at, f"{name!r} is a method's name; a variant needs a name of its own", key=True)
        try:
            method = resolve_method(item.method)
        except ValueError as exc:
            fail((*at, "method"), str(exc).removeprefix("method: "))
        ppo = settings(item.ppo, PPOSettings, (*at, "ppo"))
        maddpg = settings(item.maddpg, MADDPGSettings, (*at, "maddpg"))
        variants.append(Variant(name, method, spec_file(item.spec, (*at, "spec")), ppo, maddpg))
    experiment = Experiment(
        name=top.name or file.path.stem,
        scenario=top.scenario,
        methods=tuple(methods),
        seeds=tuple(top.seeds),
        spec=spec,
        env_steps=top.env_steps,
        eval_episodes=TrainConfig.eval_episodes if top.eval_episodes is None else top.eval_episodes,
        variants=tuple(variants),
        **overrides,
    )
    one_per_method: dict[str, TrainConfig] = {}  # each variant is a method of its own here
    for cell in experiment.cells():
        one_per_method.setdefault(cell.method, cell)
    for config in one_per_method.values():  # the overrides' values, as TrainConfig checks them
        try:
            config.validate()
        except ValueError as exc:
            key, _, message = str(exc).partition(": ")
            group, _, name = key.rpartition(".")
            group = group or "train"
            at = (group, name) if name in overrides.get(group, {}) else ()
            raise InputError(f"{group}.{name}", message, file.where(at) if at else str(file.path)) from None
    return experiment


def load_or_exit(parser: argparse.ArgumentParser, path: Path) -> Experiment:
    """:func:`load_experiment` for a command line: a bad file exits 2 with its located error."""
    try:
        return load_experiment(path)
    except ExperimentError as exc:
        parser.exit(2, f"error: {exc}\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.experiment", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", type=Path, help="an experiment YAML file (experiments/*.yaml)")
    experiment = load_or_exit(parser, parser.parse_args(argv).file)
    cells = experiment.cells()
    print(
        f"{experiment.name}: {experiment.scenario}, {len(experiment.methods)} methods"
        + (f" and {len(experiment.variants)} variants" if experiment.variants else "")
        + f" x {len(experiment.seeds)} seeds"
    )
    for config in cells:
        print(f"  {config.method:<26} seed {config.seed}  {config.env_steps:>9,} env steps")
    print(f"{len(cells)} trainings, {sum(c.env_steps for c in cells):,} env steps in all")
    first = cells[0]
    where = "samples its envs itself" if first.env_runners == 0 else f"has {first.env_runners} env runners"
    print(f"each training {where} ({first.envs} envs)")


if __name__ == "__main__":
    main()
