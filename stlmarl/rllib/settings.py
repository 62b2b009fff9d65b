"""The names and hyper-parameters a job's command line needs, without importing RLlib or torch.

``jobs.train`` checks its flags against these (and :mod:`stlmarl.methods`) before anything heavy
loads: a typo in a flag answers in about a second, ``--help`` too. :mod:`~stlmarl.rllib.algorithms`
and :mod:`~stlmarl.rllib.mappo` build on them.
"""

from __future__ import annotations

import math
import typing
from dataclasses import field, fields
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

#: the env runners a training can sample with: ``batched`` (:mod:`stlmarl.rllib.batched_runner`,
#: the built-in scenarios' default; stateless modules) or ``rllib`` (RLlib's own env runner and the
#: shield connector: recurrent modules, MADDPG, the reference in tests)
SAMPLERS = ("batched", "rllib")

#: named model configs of :class:`~stlmarl.rllib.mappo.MaskedActorCritic` (``jobs.train --model``)
MODELS: dict[str, dict[str, Any]] = {
    "mlp": {},
    "gru": {"recurrent": "gru", "rnn_hidden": 64, "max_seq_len": 20},
}


#: a number > 0, >= 0, in (0, 1]
Positive = Annotated[float, Field(gt=0)]
PositiveInt = Annotated[int, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(gt=0, le=1)]


@dataclass(config=ConfigDict(strict=True))
class PPOSettings:
    """PPO (and A2C) hyper-parameters; batch sizes count env steps (all agents of one step are
    one). MAA2C ignores ``minibatch_size``, ``num_epochs`` and the clips: one step on the whole
    batch, nothing clipped but the gradient norm. Types and bounds are checked when one is made
    (pydantic, strict: an int for a float, not a bool for an int): :func:`check_settings`."""

    train_batch_size: PositiveInt = 1024  # env steps per training iteration (over all env runners)
    minibatch_size: PositiveInt = 256
    num_epochs: PositiveInt = 5
    lr: Positive = 3e-4
    gamma: Fraction = 0.99
    lambda_: Annotated[float, Field(ge=0, le=1)] = 0.95
    clip_param: Positive = 0.2
    entropy_coeff: NonNegative = 0.01
    vf_loss_coeff: NonNegative = 0.5
    # RLlib clamps the squared value error at this (default 10), which zeroes the critic's gradient
    # wherever the error is larger: with returns of -100 and more the critic never learns them
    vf_clip_param: Positive = math.inf
    grad_clip: Positive = 10.0
    # env steps per sub-env in one sample call: A2C's n of the n-step return; "auto": the batch
    # split over the runners' sub-envs (1024 / (2 x 8) = 64)
    rollout_fragment_length: PositiveInt | Literal["auto"] = "auto"
    model: dict[str, Any] = field(default_factory=dict)  # MaskedActorCritic model_config


@dataclass(config=ConfigDict(strict=True))
class MADDPGSettings:
    """MADDPG hyper-parameters (:class:`~stlmarl.rllib.maddpg.MADDPGConfig`, whose defaults are
    these): the paper's table (actor and critic lr 1e-3, discount 0.95, batch 1024, buffer 1e6,
    Adam, 64-unit ReLU layers) and, where it is silent, the original code's (tau 0.01, one update
    per 100 env steps after 25 x 1024, gradient norm clipped at 0.5, logit regularizer 1e-3).
    Batch: rows per agent and update; buffer, starts and the update period: env steps."""

    actor_lr: Positive = 1e-3
    critic_lr: Positive = 1e-3
    gamma: Fraction = 0.95
    tau: Fraction = 0.01
    train_batch_size: PositiveInt = 1024
    buffer_capacity: PositiveInt = 1_000_000
    learning_starts: Annotated[int, Field(ge=0)] = 25 * 1024
    env_steps_per_update: PositiveInt = 100
    grad_clip: Positive = 0.5
    actor_regularization: NonNegative = 1e-3
    rollout_fragment_length: PositiveInt = 25  # env steps per sub-env in one sample call
    model: dict[str, Any] = field(default_factory=dict)  # MADDPGModule model_config

    def training_kwargs(self) -> dict[str, Any]:
        """These settings as ``MADDPGConfig.training`` takes them (all but the module's model
        and the sampling fragment, which the builder applies itself)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["train_batch_size_per_learner"] = values.pop("train_batch_size")
        for key in ("model", "rollout_fragment_length"):
            values.pop(key)
        return values


class SettingsError(ValueError):
    """A setting of the wrong type or out of bounds: ``key`` names it (``<group>.<field>``)."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key, self.message = key, message


def check_settings(cls: type, values: dict[str, Any], group: str) -> Any:
    """``cls(**values)``, or :class:`SettingsError` naming the first bad field as
    ``<group>.<field>`` with what it must be (an unknown field: the allowed ones)."""
    allowed = [f.name for f in fields(cls)]
    unknown = [key for key in values if key not in allowed]
    if unknown:
        raise SettingsError(f"{group}.{unknown[0]}", f"not a setting; allowed: {', '.join(allowed)}")
    try:
        return cls(**values)
    except ValidationError as exc:
        raise _settings_error(exc, group) from None


def check_field(cls: type, name: str, value: Any, group: str) -> Any:
    """``value`` for field ``name`` of the dataclass ``cls`` (a settings class, or any other such
    as ``TrainConfig``), checked against the field's type and bounds as :func:`check_settings`
    checks them (strict: an int for a float, never a bool for an int); :class:`SettingsError`
    names it as ``<group>.<name>``."""
    hint = typing.get_type_hints(cls, include_extras=True)[name]
    try:
        return TypeAdapter(hint, config=ConfigDict(strict=True)).validate_python(value)
    except ValidationError as exc:
        raise _settings_error(exc, group, (name, value)) from None


def _settings_error(exc: ValidationError, group: str, field_value: tuple[str, Any] | None = None) -> SettingsError:
    """pydantic's first error as :class:`SettingsError` ``<group>.<field>: <rule>, got <value>``;
    ``field_value``: the field and the value checked alone (else both come from the error)."""
    error = exc.errors()[0]
    if field_value is None:
        field_value = (str(error["loc"][0]) if error["loc"] else "?", error["input"])
    name, value = field_value
    return SettingsError(f"{group}.{name}", f"{_phrase(error)}, got {value!r}")


def _phrase(error: dict) -> str:
    """pydantic's error as a short rule: ``must be int``, ``must be > 0``."""
    kind, context = error["type"], error.get("ctx") or {}
    bounds = {"greater_than": "> {gt}", "greater_than_equal": ">= {ge}", "less_than_equal": "<= {le}"}
    if kind in bounds:
        return "must be " + bounds[kind].format(**{k: f"{v:g}" for k, v in context.items()})
    names = {"int": "int", "float": "float", "bool": "bool", "dict": "a mapping", "literal": "one of"}
    for prefix, name in names.items():
        if kind.startswith(prefix):
            return f"must be {name}" + (f" {context.get('expected', '')}" if prefix == "literal" else "")
    return error["msg"]


#: each settings group (``stlmarl.methods.Algorithm.settings``) and its settings class
SETTINGS: dict[str, type] = {"ppo": PPOSettings, "maddpg": MADDPGSettings}


def algorithm_settings(group: str, values: dict[str, Any], model: dict[str, Any] | None = None) -> Any:
    """The settings object of ``group`` from a run's ``values`` (its ``ppo`` or ``maddpg``
    field), checked (:func:`check_settings`); ``model`` (PPO's: the module's model config)
    replaces ``values["model"]``."""
    values = {key: value for key, value in values.items() if key != "model" or model is None}
    if model is not None:
        values["model"] = model
    return check_settings(SETTINGS[group], values, group)
