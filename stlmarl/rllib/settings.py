"""The names and hyper-parameters a job's command line needs, without importing RLlib or torch.

``jobs.train`` checks its flags against these (and :mod:`stlmarl.methods`) before anything heavy
loads: a typo in a flag answers in about a second, ``--help`` too. :mod:`~stlmarl.rllib.algorithms`
and :mod:`~stlmarl.rllib.mappo` build on them.
"""

from __future__ import annotations

import math
from dataclasses import field, fields
from typing import Annotated, Any, Literal

from pydantic import Field
from pydantic.dataclasses import dataclass

from stlmarl.checks import STRICT, Fraction, NonNegative, Positive, PositiveInt, check

#: the env runners a training can sample with: ``batched`` (:mod:`stlmarl.rllib.batched_runner`,
#: the built-in scenarios' default; stateless modules) or ``rllib`` (RLlib's own env runner and the
#: shield connector: recurrent modules, MADDPG, the reference in tests)
SAMPLERS = ("batched", "rllib")

#: named model configs of :class:`~stlmarl.rllib.mappo.MaskedActorCritic` (``jobs.train --model``)
MODELS: dict[str, dict[str, Any]] = {
    "mlp": {},
    "gru": {"recurrent": "gru", "rnn_hidden": 64, "max_seq_len": 20},
}


@dataclass(config=STRICT)
class PPOSettings:
    """PPO (and A2C) hyper-parameters; batch sizes count env steps (all agents of one step are
    one). MAA2C ignores ``minibatch_size``, ``num_epochs`` and the clips: one step on the whole
    batch, nothing clipped but the gradient norm. Types and bounds are checked when one is made
    (pydantic, strict: an int for a float, not a bool for an int): :func:`stlmarl.checks.check`."""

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


@dataclass(config=STRICT)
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


#: each settings group (``stlmarl.methods.Algorithm.settings``) and its settings class
SETTINGS: dict[str, type] = {"ppo": PPOSettings, "maddpg": MADDPGSettings}


def algorithm_settings(group: str, values: dict[str, Any], model: dict[str, Any] | None = None) -> Any:
    """The settings object of ``group`` from a run's ``values`` (its ``ppo`` or ``maddpg``
    field), checked (:func:`stlmarl.checks.check`: :class:`~stlmarl.checks.InputError` names the
    key); ``model`` (PPO's: the module's model config) replaces ``values["model"]``."""
    values = {key: value for key, value in values.items() if key != "model" or model is None}
    if model is not None:
        values["model"] = model
    return check(SETTINGS[group], values, group)
