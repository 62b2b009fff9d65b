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
from typing import Any

import yaml

from envs.scenarios import ScenarioError, get_scenario
from jobs.run_config import TrainConfig
from stlmarl.checks import InputError, check_field
from stlmarl.methods import ALGORITHMS, Method, resolve_method
from stlmarl.rllib import PPOSettings
from stlmarl.rllib.settings import MADDPGSettings
from stlmarl.stl import STLError, load_spec

KEYS = ("name", "scenario", "spec", "methods", "seeds", "env_steps", "eval_episodes", "train", "ppo", "maddpg")
REQUIRED = ("scenario", "methods", "seeds")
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
)


class ExperimentError(ValueError):
    """A bad experiment file: ``where`` is ``file:line:column`` (1-based) of the key at fault."""

    def __init__(self, where: str, key: str, message: str):
        super().__init__(f"{where}: {key}: {message}")
        self.where, self.key = where, key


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

    def cells(self) -> list[TrainConfig]:
        """One training per (method, seed), methods outermost; laid out as :data:`CELL_LAYOUT`
        unless ``train`` sets the layout."""
        layout = {} if self.train.keys() & CELL_LAYOUT.keys() else CELL_LAYOUT
        return [
            TrainConfig(
                **layout,
                **self.train,
                scenario=self.scenario,
                algorithm=method.algorithm,
                reward=method.reward,
                shield=method.shield,
                seed=seed,
                env_steps=self.env_steps or get_scenario(self.scenario).env_steps,
                eval_episodes=self.eval_episodes,
                spec=self.spec,
                ppo=dict(self.ppo) if ALGORITHMS[method.algorithm].settings == "ppo" else {},
                maddpg=dict(self.maddpg) if ALGORITHMS[method.algorithm].settings == "maddpg" else {},
            )
            for method in self.methods
            for seed in self.seeds
        ]


def load_experiment(path: str | Path) -> Experiment:
    """Parse and check the experiment file ``path`` (:class:`ExperimentError` names the key)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ExperimentError(str(path), "file", f"cannot read it: {exc.strerror}") from None
    try:
        root = yaml.compose(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else str(path)
        raise ExperimentError(where, "file", f"not valid YAML: {getattr(exc, 'problem', exc)}") from None
    return _Checker(path, root).experiment()


class _Checker:
    """Walks the composed YAML, so that every error can name its key's line and column."""

    def __init__(self, path: Path, root: yaml.Node | None):
        self.path, self.root = path, root

    def fail(self, node: yaml.Node | None, key: str, message: str) -> typing.NoReturn:
        where = f"{self.path}:{node.start_mark.line + 1}:{node.start_mark.column + 1}" if node else str(self.path)
        raise ExperimentError(where, key, message)

    def mapping(self, node: yaml.Node | None, key: str) -> dict[str, tuple[yaml.Node, yaml.Node]]:
        """``{key: (key node, value node)}`` of a YAML mapping."""
        if not isinstance(node, yaml.MappingNode):
            self.fail(node, key, "must be a mapping")
        out = {}
        for k, v in node.value:
            if not isinstance(k, yaml.ScalarNode) or k.tag != "tag:yaml.org,2002:str":
                self.fail(k, key, f"keys are names, got {k.value!r}")
            if k.value in out:
                self.fail(k, f"{key}.{k.value}" if key != "file" else k.value, "given twice")
            out[k.value] = (k, v)
        return out

    def value(self, node: yaml.Node) -> Any:
        return yaml.safe_load(yaml.serialize(node))

    def experiment(self) -> Experiment:
        top = self.mapping(self.root, "file")
        for key, (knode, _) in top.items():
            if key not in KEYS:
                self.fail(knode, key, f"unknown key; allowed: {', '.join(KEYS)}")
        for key in REQUIRED:
            if key not in top:
                self.fail(self.root, key, "missing (required: " + ", ".join(REQUIRED) + ")")
        fields: dict[str, Any] = {"name": self.path.stem}
        if "name" in top:
            fields["name"] = self.string(top["name"][1], "name")
        scenario = fields["scenario"] = self.string(top["scenario"][1], "scenario")
        try:
            get_scenario(scenario)
        except ScenarioError as exc:
            self.fail(top["scenario"][1], "scenario", str(exc))
        if "spec" in top and self.value(top["spec"][1]) is not None:
            fields["spec"] = self.spec_file(top["spec"][1])
        fields["methods"] = self.methods(top["methods"][1])
        fields["seeds"] = self.seeds(top["seeds"][1])
        for key, least in (("env_steps", 1), ("eval_episodes", 0)):
            if key in top and self.value(top[key][1]) is not None:
                fields[key] = self.integer(top[key][1], key, least)
        fields["train"] = self.overrides(top.get("train"), "train", TrainConfig, exclude=OWN_FIELDS)
        fields["ppo"] = self.overrides(top.get("ppo"), "ppo", PPOSettings)
        fields["maddpg"] = self.overrides(top.get("maddpg"), "maddpg", MADDPGSettings)
        experiment = Experiment(**fields)
        one_per_method: dict[str, TrainConfig] = {}
        for cell in experiment.cells():
            one_per_method.setdefault(cell.method, cell)
        for config in one_per_method.values():  # the overrides' values, as TrainConfig checks them
            try:
                config.validate()
            except ValueError as exc:
                key = str(exc).split(":")[0]
                group, _, name = key.rpartition(".")
                group = group or "train"
                node = None
                if name in fields.get(group, {}):
                    node = self.mapping(top[group][1], group)[name][1]
                self.fail(node, f"{group}.{name}", str(exc).split(": ", 1)[-1])
        return experiment

    def string(self, node: yaml.Node, key: str) -> str:
        value = self.value(node)
        if not isinstance(value, str) or not value:
            self.fail(node, key, f"must be a non-empty string, got {value!r}")
        return value

    def integer(self, node: yaml.Node, key: str, least: int) -> int:
        value = self.value(node)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            self.fail(node, key, f"must be an integer >= {least}, got {value!r}")
        return value

    def spec_file(self, node: yaml.Node) -> str:
        spec = Path(self.string(node, "spec"))
        spec = spec if spec.is_absolute() else self.path.parent / spec
        try:
            load_spec(spec)
        except STLError as exc:
            self.fail(node, "spec", str(exc))
        return str(spec)

    def methods(self, node: yaml.Node) -> tuple[Method, ...]:
        if not isinstance(node, yaml.SequenceNode) or not node.value:
            self.fail(node, "methods", "must be a non-empty list of method names")
        methods: list[Method] = []
        for i, item in enumerate(node.value):
            name = self.string(item, f"methods[{i}]")
            try:
                method = resolve_method(name)
            except ValueError as exc:
                self.fail(item, f"methods[{i}]", str(exc).removeprefix("method: "))
            if method in methods:
                first = node.value[methods.index(method)].value
                self.fail(item, f"methods[{i}]", f"{name!r} is the cell {method.cell}, already listed as {first!r}")
            methods.append(method)
        return tuple(methods)

    def seeds(self, node: yaml.Node) -> tuple[int, ...]:
        if not isinstance(node, yaml.SequenceNode) or not node.value:
            self.fail(node, "seeds", "must be a non-empty list of integers")
        seeds = [self.integer(item, f"seeds[{i}]", 0) for i, item in enumerate(node.value)]
        for i, seed in enumerate(seeds):
            if seed in seeds[:i]:
                self.fail(node.value[i], f"seeds[{i}]", f"{seed} is listed twice")
        return tuple(seeds)

    def overrides(self, pair: tuple | None, key: str, cls: type, exclude: tuple[str, ...] = ()) -> dict:
        """``train:`` / ``ppo:`` / ``maddpg:``: each key a field of ``cls`` (less ``exclude``), of
        its type and within its bounds (:func:`stlmarl.checks.check_field`)."""
        if pair is None or self.value(pair[1]) is None:
            return {}
        allowed = [f.name for f in dataclasses.fields(cls) if f.name not in exclude]
        out = {}
        for name, (knode, vnode) in self.mapping(pair[1], key).items():
            if name not in allowed:
                self.fail(knode, f"{key}.{name}", f"not a setting here; allowed: {', '.join(allowed)}")
            try:
                out[name] = check_field(cls, name, self.value(vnode), key)
            except InputError as exc:
                self.fail(vnode, exc.key, exc.message)
        return out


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
        f"{experiment.name}: {experiment.scenario}, {len(experiment.methods)} methods x {len(experiment.seeds)} seeds"
    )
    for config in cells:
        print(f"  {config.method:<26} seed {config.seed}  {config.env_steps:>9,} env steps")
    print(f"{len(cells)} trainings, {sum(c.env_steps for c in cells):,} env steps in all")
    first = cells[0]
    where = "samples its envs itself" if first.env_runners == 0 else f"has {first.env_runners} env runners"
    print(f"each training {where} ({first.envs} envs)")


if __name__ == "__main__":
    main()
