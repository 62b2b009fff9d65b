"""The names and hyper-parameters a job's command line needs, without importing RLlib or torch.

``jobs.train`` checks its flags against these (and :mod:`stlmarl.methods`) before anything heavy
loads: a typo in a flag answers in about a second, ``--help`` too. :mod:`~stlmarl.rllib.algorithms`
and :mod:`~stlmarl.rllib.mappo` build on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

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
