"""MAPPO's RLModule: an actor on the agent's observation, a critic on the global state, masking.

Input: the observation dicts of :class:`stlmarl.rllib.env.ParallelEnvAdapter` (``observation``,
``state`` = global state ++ one-hot agent id) plus, with the shield, ``action_mask`` from
:class:`stlmarl.rllib.shield_connector.ShieldConnector`. The actor maps ``observation`` to logits
and adds ``log(action_mask)`` (clamped to the smallest float, so a masked action has probability
0 but no NaN appears, also on the all-zero masks of zero-padded rows) in exploration, inference
*and* training, so PPO's ratio and entropy are computed under the mask the sampler used. The
critic reads ``state`` (``central_critic=True``, MAPPO) or the agent's own ``observation``
(``False``: independent PPO).

``model_config`` keys (defaults in :data:`DEFAULTS`): ``actor_hidden``, ``critic_hidden`` (layer
widths), ``activation`` (``tanh`` or ``relu``), ``central_critic``, and the recurrent option:

- ``recurrent``: ``None`` (MLPs) or ``"gru"``: actor and critic each become hidden layers -> a GRU
  of width ``rnn_hidden`` -> a linear head, as the paper's MAPPO (an RNN policy and critic).
- ``max_seq_len`` (RLlib's own key, default 20): the learner trains on sequences of this many
  steps, zero-padded, each started from the state the sampler had there.

State (recurrent only): ``Columns.STATE_IN`` / ``STATE_OUT`` = ``{"actor": [B, H], "critic": [B, H]}``;
:meth:`get_initial_state` gives zeros (numpy, no batch axis), the state of an agent's first step.
Inputs then carry a time axis, ``[B, T, ...]`` (RLlib's ``AddTimeDimToBatchAndZeroPad``). The
critic's GRU state is sampled with the actor's, so that the learner can start each sequence's
value estimate from it: on env runners (``inference_only``) a recurrent module keeps its critic
(an MLP module drops it).

How to use (RLlib's own PPO learner trains it)::

    RLModuleSpec(module_class=MaskedActorCritic, model_config={"actor_hidden": [64, 64]})
    RLModuleSpec(module_class=MaskedActorCritic, model_config=MODELS["gru"])
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, ValueFunctionAPI
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override
from ray.rllib.utils.torch_utils import FLOAT_MIN
from torch import nn

from .env import OBSERVATION, STATE
from .numpy_policy import NumpyActor
from .shield_connector import ACTION_MASK

DEFAULTS: dict[str, Any] = {
    "actor_hidden": (64, 64),
    "critic_hidden": (128, 128),
    "activation": "tanh",
    "central_critic": True,
    "recurrent": None,
    "rnn_hidden": 64,
}
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
_RECURRENT = (None, "gru")
_RLLIB_MODEL_KEYS = frozenset(f.name for f in dataclasses.fields(DefaultModelConfig))


def _linear(n_in: int, n_out: int, gain: float) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, gain=gain)
    nn.init.zeros_(layer.bias)
    return layer


def _hidden_layers(n_in: int, hidden: tuple[int, ...], activation: str) -> tuple[list[nn.Module], int]:
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layers += [_linear(width, h, 2**0.5), _ACTIVATIONS[activation]()]
        width = h
    return layers, width


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str, out_gain: float) -> nn.Sequential:
    """An MLP with orthogonal init (gain sqrt(2) inside, ``out_gain`` on the last layer)."""
    layers, width = _hidden_layers(n_in, hidden, activation)
    return nn.Sequential(*layers, _linear(width, n_out, out_gain))


def masked_logits(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``logits + log(mask)``, the log clamped to the smallest float: a masked action (0) gets
    probability 0 and no NaN appears, also on all-zero masks; ``mask=None``: ``logits``."""
    if mask is None:
        return logits
    return logits + torch.clamp(torch.log(mask), min=FLOAT_MIN)


class RecurrentNet(nn.Module):
    """Hidden layers -> GRU (width ``rnn_hidden``) -> linear head; orthogonal init, zero biases.

    :meth:`forward` maps inputs ``[B, T, n_in]`` and a state ``[B, H]`` to outputs
    ``[B, T, n_out]`` and the state after the last step ``[B, H]``."""

    def __init__(
        self, n_in: int, hidden: tuple[int, ...], *, rnn_hidden: int, n_out: int, activation: str, out_gain: float
    ):
        super().__init__()
        layers, width = _hidden_layers(n_in, hidden, activation)
        self.encoder = nn.Sequential(*layers)
        self.gru = nn.GRU(width, rnn_hidden, batch_first=True)
        for name, weight in self.gru.named_parameters():
            if name.startswith("weight"):
                nn.init.orthogonal_(weight)
            else:
                nn.init.zeros_(weight)
        self.head = _linear(rnn_hidden, n_out, out_gain)

    def core(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The GRU's outputs ``[B, T, H]`` and last state ``[B, H]`` (no head)."""
        out, last = self.gru(self.encoder(x), state.unsqueeze(0).contiguous())
        return out, last.squeeze(0)

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, last = self.core(x, state)
        return self.head(out), last


class MaskedActorCritic(TorchRLModule, ValueFunctionAPI, InferenceOnlyAPI):
    """Actor-critic with action masking, an optional centralized critic and an optional GRU (see
    the module doc)."""

    @override(RLModule)
    def setup(self) -> None:
        config = {**DEFAULTS, **(self.model_config or {})}
        # RLlib merges its own DefaultModelConfig keys in (vf_share_layers, max_seq_len, ...)
        unknown = sorted(set(config) - set(DEFAULTS) - _RLLIB_MODEL_KEYS)
        if unknown:
            raise ValueError(f"unknown model_config key(s) {unknown}; allowed: {sorted(DEFAULTS)} and max_seq_len")
        if config["activation"] not in _ACTIVATIONS:
            raise ValueError(f"model_config 'activation' must be one of {sorted(_ACTIVATIONS)}")
        if config["recurrent"] not in _RECURRENT:
            raise ValueError(f"model_config 'recurrent' must be one of {list(_RECURRENT)}, got {config['recurrent']!r}")
        space = self.observation_space
        if OBSERVATION not in getattr(space, "spaces", {}):
            raise ValueError(f"observations must be dicts with {OBSERVATION!r} (ParallelEnvAdapter); got {space}")
        self.central_critic = bool(config["central_critic"])
        critic_key = STATE if self.central_critic else OBSERVATION
        if critic_key not in space.spaces:
            raise ValueError(f"a central critic needs {STATE!r} in the observations (critic_state=True)")
        self._critic_key = critic_key
        self.recurrent = config["recurrent"] is not None
        n_actions, activation = self.action_space.n, config["activation"]
        n_actor, n_critic = space[OBSERVATION].shape[0], space[critic_key].shape[0]
        actor_hidden, critic_hidden = tuple(config["actor_hidden"]), tuple(config["critic_hidden"])
        if self.recurrent:
            self._rnn_hidden = int(config["rnn_hidden"])
            recurrent = {"rnn_hidden": self._rnn_hidden, "activation": activation}
            self.actor = RecurrentNet(n_actor, actor_hidden, n_out=n_actions, out_gain=0.01, **recurrent)
            self.critic = RecurrentNet(n_critic, critic_hidden, n_out=1, out_gain=1.0, **recurrent)
        else:
            self.actor = mlp(n_actor, actor_hidden, n_actions, activation, 0.01)
            self.critic = mlp(n_critic, critic_hidden, 1, activation, 1.0)

    @override(RLModule)
    def get_initial_state(self) -> dict[str, np.ndarray]:
        if not self.recurrent:
            return {}
        zeros = np.zeros(self._rnn_hidden, dtype=np.float32)
        return {"actor": zeros, "critic": zeros.copy()}

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        # a recurrent critic's state is advanced while sampling (see the module doc)
        return [] if self.recurrent else ["critic"]

    def numpy_actor(self) -> NumpyActor | None:
        """The MLP actor in numpy on views of its weights, for the batched sampler's inference
        (:mod:`.numpy_policy`); None for a recurrent module."""
        return None if self.recurrent else NumpyActor(self.actor)

    def _actor(self, batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The masked logits and, recurrent, the actor's state after the last step (else None)."""
        obs = batch[Columns.OBS]
        if not self.recurrent:
            return masked_logits(self.actor(obs[OBSERVATION]), obs.get(ACTION_MASK)), None
        logits, state = self.actor(obs[OBSERVATION], batch[Columns.STATE_IN]["actor"])
        return masked_logits(logits, obs.get(ACTION_MASK)), state

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        logits, actor_state = self._actor(batch)
        if not self.recurrent:
            return {Columns.ACTION_DIST_INPUTS: logits}
        critic_input = batch[Columns.OBS][self._critic_key]
        _, critic_state = self.critic.core(critic_input, batch[Columns.STATE_IN]["critic"])
        return {
            Columns.ACTION_DIST_INPUTS: logits,
            Columns.STATE_OUT: {"actor": actor_state, "critic": critic_state},
        }

    @override(RLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        # the learner needs no state out: the critic runs in compute_values
        return {Columns.ACTION_DIST_INPUTS: self._actor(batch)[0]}

    @override(ValueFunctionAPI)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        """Values ``[B]`` (MLP) or ``[B, T]`` (recurrent, from ``STATE_IN["critic"]``)."""
        x = batch[Columns.OBS][self._critic_key]
        if not self.recurrent:
            return self.critic(x).squeeze(-1)
        values, _ = self.critic(x, batch[Columns.STATE_IN]["critic"])
        return values.squeeze(-1)
