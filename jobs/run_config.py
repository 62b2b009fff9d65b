"""A training run's configuration: :class:`TrainConfig`, how a run saves it and how it is read back.

``jobs.train`` builds one from its flags, ``jobs.experiment`` one per cell of an experiment
file; a run saves its resolved form (every setting, as trained) as the ``config.yaml`` artifact
(:func:`write_config`), and ``jobs.resume`` and ``jobs.evaluate`` read it back
(:func:`read_config`). A sweep recognises a finished cell by :meth:`TrainConfig.identity`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic.dataclasses import dataclass

from envs.scenarios import ScenarioError, get_scenario
from stlmarl.checks import STRICT, Name, NonNegativeInt, PositiveInt, check
from stlmarl.methods import ALGORITHMS, REWARDS, Method
from stlmarl.rllib import MODELS
from stlmarl.rllib.settings import SAMPLERS

#: the artifact a run's resolved configuration is saved as
CONFIG_ARTIFACT = "config.yaml"


@dataclass(config=STRICT)
class TrainConfig:
    """One training run. Env steps count joint steps (all agents of one step are one).

    Each field's type and bounds are checked when one is made (a schema of
    :mod:`stlmarl.checks`: :func:`checked` names the bad key); :meth:`validate` checks the
    fields against each other and against the scenario.

    Its fields are of three kinds for a sweep's cell identity (:meth:`identity`): those that
    define the experiment (:data:`DEFINING`), those that say where a run logs and how often it
    checkpoints (:data:`OPERATIONAL`), and the rest (the sampling layout, a new field), which
    count when not at their defaults.
    """

    scenario: Name = "traffic_jam"  # a name in envs.scenarios.SCENARIOS, or module:attribute (a user's Scenario)
    algorithm: Literal[tuple(ALGORITHMS)] = "mappo"  # mappo, maa2c or maddpg (stlmarl.methods.ALGORITHMS)
    reward: Literal[REWARDS] = "stl"  # stl: train on the STL reward; baseline: on the env's hand reward
    shield: bool = True  # mask the actions the STL safety shield does not certify
    seed: int = 0
    env_steps: PositiveInt | None = None  # stop once this many env steps were sampled; None: the scenario's budget
    env_runners: NonNegativeInt = 2  # Ray actors sampling in parallel (1 CPU each)
    envs_per_runner: PositiveInt = 8  # masked in one batched shield pass per runner step (bench.shield_overhead)
    shared_policy: bool = True  # one module for all agents (else one per agent)
    model: Literal[tuple(MODELS)] = "mlp"  # mlp or gru (stlmarl.rllib.MODELS); ppo["model"] overrides single keys
    # batched: all sub-envs of a runner as one batch (stlmarl.rllib.batched_runner); rllib: RLlib's
    # own env runner. The gru model always samples with rllib (see sampler_used)
    sampler: Literal[SAMPLERS] = "batched"
    checkpoint_every: NonNegativeInt = 10  # iterations; 0: only at the end
    eval_episodes: NonNegativeInt = 20  # greedy (and as many sampled) held-out episodes after training; 0: none
    output: str = "runs"  # checkpoints go to <output>/<run name>/
    experiment: str = ""  # MLflow experiment; default: the scenario name
    variant: str = ""  # an experiment file's name for a variant of the method (its own row in reports)
    spec: str = ""  # a user's STL spec file (reward, shield, the env's constants); default: the scenario's
    env_config: dict = field(default_factory=dict)  # keywords of the scenario's env
    ppo: dict = field(default_factory=dict)  # stlmarl.rllib.PPOSettings fields (mappo, maa2c)
    maddpg: dict = field(default_factory=dict)  # stlmarl.rllib.settings.MADDPGSettings fields (maddpg)

    def validate(self) -> None:
        """Check the fields against each other and the scenario: ``ValueError`` names the key."""
        try:
            scenario = get_scenario(self.scenario)
        except ScenarioError as exc:
            raise ValueError(f"scenario: {exc}") from None
        if self.shield and not scenario.shieldable:
            raise ValueError(
                f"shield: scenario {self.scenario!r} cannot be shielded (its env has no snapshot() and "
                "scenario_model(): envs.scenarios); train a method without the shield, e.g. mappo_noshield"
            )
        if ALGORITHMS[self.algorithm].settings != "ppo" and self.model != "mlp":
            raise ValueError(f"model: {self.algorithm}'s actor and critic are MLPs, not {self.model!r}")
        self.algorithm_settings()  # its type and bounds (stlmarl.checks.InputError names the key)
        if self.spec and not Path(self.spec).is_file():
            raise ValueError(f"spec: no file {self.spec!r}")

    @property
    def spec_file(self) -> Path:
        """The STL spec this run trains, shields and scores with."""
        return Path(self.spec) if self.spec else get_scenario(self.scenario).spec_path

    @property
    def mlflow_experiment(self) -> str:
        """The MLflow experiment the run logs to: ``experiment``, else the scenario's name (for
        a user's ``module:attribute`` scenario, its ``Scenario.name``)."""
        return self.experiment or get_scenario(self.scenario).name

    @property
    def envs(self) -> int:
        """The sub-envs this run samples: ``envs_per_runner`` on each env runner, or on the
        driver when it has none."""
        return max(self.env_runners, 1) * self.envs_per_runner

    @property
    def env_kwargs(self) -> dict:
        """The scenario env's keywords: ``env_config``, plus ``spec`` when a user's spec is given."""
        return {**self.env_config, "spec": self.spec} if self.spec else dict(self.env_config)

    @property
    def model_config(self) -> dict:
        """The MAPPO / MAA2C module's model config: the named ``model``, ``ppo["model"]``'s keys over it."""
        return {**MODELS[self.model], **self.ppo.get("model", {})}

    @property
    def sampler_used(self) -> str:
        """The sampler this run samples with: ``sampler``, but ``rllib`` for a recurrent model
        (the batched sampler runs stateless modules: the MLP actor of MAPPO, MAA2C and MADDPG)."""
        recurrent = self.model_config.get("recurrent")
        return "rllib" if not ALGORITHMS[self.algorithm].batched or recurrent else self.sampler

    @property
    def settings_group(self) -> str:
        """The field holding this run's algorithm settings: ``ppo`` or ``maddpg``
        (:attr:`stlmarl.methods.Algorithm.settings`)."""
        return ALGORITHMS[self.algorithm].settings

    def algorithm_settings(self) -> Any:
        """The algorithm's settings object (``PPOSettings`` with :attr:`model_config` as its
        model, or ``MADDPGSettings``) from this run's :attr:`settings_group` field."""
        from stlmarl.rllib.settings import algorithm_settings

        model = self.model_config if self.settings_group == "ppo" else None
        return algorithm_settings(self.settings_group, getattr(self, self.settings_group), model)

    @property
    def method(self) -> str:
        """The run's method as reports name it: its ``variant`` if it is one, else the paper's
        name of its cell (``stl_guided``, ``mappo``, ...), else the cell's name (:mod:`stlmarl.methods`)."""
        return self.variant or Method(self.algorithm, self.reward, self.shield).name

    def identity(self) -> dict[str, Any]:
        """What defines this run as an experiment, for a sweep's cell identity
        (``jobs.sweep.cell_id``): the :data:`DEFINING` fields, every other field but the
        :data:`OPERATIONAL` ones where it is not at its default, and the spec's content (its
        parsed YAML, whatever its path or comments) instead of its path. So a new field with a
        default leaves every identity as it was, and a field set away from its default changes
        it. Changing a default is a change of the code, which no cell identity records (as none
        records the code a cell was trained with)."""
        values = dataclasses.asdict(self)
        out = {name: values[name] for name in DEFINING}
        for f in dataclasses.fields(self):
            if f.name in DEFINING or f.name in OPERATIONAL or f.name == "spec":
                continue
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            if values[f.name] != default:
                out[f.name] = values[f.name]
        out["spec"] = spec_content(self.spec_file)
        return out


#: fields that define the experiment: always in :meth:`TrainConfig.identity`
DEFINING = (
    "scenario", "algorithm", "reward", "shield", "seed", "env_steps", "model", "shared_policy", "env_config", "ppo",
    "maddpg", "eval_episodes",
)  # fmt: skip
#: fields that say where a run logs and how often it checkpoints: never in its identity
OPERATIONAL = ("output", "experiment", "checkpoint_every")


def checked(**values: Any) -> TrainConfig:
    """A :class:`TrainConfig` of ``values``, its fields' types and bounds checked
    (:class:`~stlmarl.checks.InputError` names the first bad key), then :meth:`~TrainConfig.validate`."""
    config = check(TrainConfig, values)
    config.validate()
    return config


def write_config(resolved: dict[str, Any], path: Path) -> Path:
    """Save a run's resolved configuration (``TrainConfig``'s fields with every setting
    filled in, and what the run derived: ``spec_file``, ``agents``) as YAML at ``path``."""
    path.write_text(yaml.safe_dump(resolved, sort_keys=False))
    return path


def read_config(data: dict[str, Any] | str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of a saved configuration (:func:`write_config`; its dict, or the
    file): its fields as saved, the derived keys left out, so the run goes on as it was set up.
    A field saved by a newer version that this one lacks is left out too."""
    if not isinstance(data, dict):
        data = yaml.safe_load(Path(data).read_text())
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    return check(TrainConfig, {key: value for key, value in data.items() if key in names}, "config")


def spec_content(path: str | Path) -> Any:
    """A spec file's parsed YAML: what it says, whatever its path or comments."""
    return yaml.safe_load(Path(path).read_text())


def spec_digest(path: str | Path) -> str:
    """A short hash of :func:`spec_content` (its formulas, weights and constants): runs whose
    digests differ are scored on different terms. Tagged on every run as ``spec_digest``."""
    content = json.dumps(spec_content(path), sort_keys=True, default=str)
    return hashlib.sha256(content.encode()).hexdigest()[:12]


def dumps_identity(config: TrainConfig) -> str:
    """:meth:`TrainConfig.identity` as canonical JSON (sorted keys), the text a cell id hashes."""
    return json.dumps(config.identity(), sort_keys=True, default=str)
