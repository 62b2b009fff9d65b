"""The names and hyper-parameters a job's command line needs, without importing RLlib or torch.

``jobs.train`` checks its flags against these (and :mod:`stlmarl.methods`) before anything heavy
loads: a typo in a flag answers in about a second, ``--help`` too. :mod:`~stlmarl.rllib.algorithms`
and :mod:`~stlmarl.rllib.mappo` build on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

#: the env runners a training can sample with: ``batched`` (:mod:`stlmarl.rllib.batched_runner`,
#: the built-in scenarios' default; stateless modules) or ``rllib`` (RLlib's own env runner and the
#: shield connector: recurrent modules, MADDPG, the reference in tests)
SAMPLERS = ("batched", "rllib")

#: named model configs of :class:`~stlmarl.rllib.mappo.MaskedActorCritic` (``jobs.train --model``)
MODELS: dict[str, dict[str, Any]] = {
    "mlp": {},
    "gru": {"recurrent": "gru", "rnn_hidden": 64, "max_seq_len": 20},
}


@dataclass
class PPOSettings:
    """PPO (and A2C) hyper-parameters; batch sizes count env steps (all agents of one step are
    one). MAA2C ignores ``minibatch_size``, ``num_epochs`` and the clips: one step on the whole
    batch, nothing clipped but the gradient norm."""

    train_batch_size: int = 1024  # env steps per training iteration (over all env runners)
    minibatch_size: int = 256
    num_epochs: int = 5
    lr: float = 3e-4
    gamma: float = 0.99
    lambda_: float = 0.95
    clip_param: float = 0.2
    entropy_coeff: float = 0.01
    vf_loss_coeff: float = 0.5
    # RLlib clamps the squared value error at this (default 10), which zeroes the critic's gradient
    # wherever the error is larger: with returns of -100 and more the critic never learns them
    vf_clip_param: float = math.inf
    grad_clip: float = 10.0
    # env steps per sub-env in one sample call: A2C's n of the n-step return; "auto": the batch
    # split over the runners' sub-envs (1024 / (2 x 8) = 64)
    rollout_fragment_length: int | str = "auto"
    model: dict[str, Any] = field(default_factory=dict)  # MaskedActorCritic model_config


@dataclass
class MADDPGSettings:
    """MADDPG hyper-parameters (:class:`~stlmarl.rllib.maddpg.MADDPGConfig`): the paper's table
    (actor and critic lr 1e-3, discount 0.95, batch 1024, buffer 1e6, Adam, 64-unit ReLU layers)
    and, where it is silent, the original code's (tau 0.01, one update per 100 env steps after
    25 x 1024, gradient norm clipped at 0.5, logit regularizer 1e-3). Batch: rows per agent and
    update; buffer, starts and the update period: env steps."""

    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.01
    train_batch_size: int = 1024
    buffer_capacity: int = 1_000_000
    learning_starts: int = 25 * 1024
    env_steps_per_update: int = 100
    grad_clip: float = 0.5
    actor_regularization: float = 1e-3
    rollout_fragment_length: int = 25  # env steps per sub-env in one sample call
    model: dict[str, Any] = field(default_factory=dict)  # MADDPGModule model_config


#: each settings group (``stlmarl.methods.Algorithm.settings``) and its settings class
SETTINGS: dict[str, type] = {"ppo": PPOSettings, "maddpg": MADDPGSettings}


def algorithm_settings(group: str, values: dict[str, Any], model: dict[str, Any] | None = None) -> Any:
    """The settings object of ``group`` from a run's ``values`` (its ``ppo`` or ``maddpg``
    field); ``model`` (PPO's: the module's model config) replaces ``values["model"]``."""
    values = {key: value for key, value in values.items() if key != "model" or model is None}
    if model is not None:
        values["model"] = model
    return SETTINGS[group](**values)
