"""MAPPO's RLModule: an actor on the agent's observation, a critic on the global state, masking.

Input: the observation dicts of :class:`stlmarl.rllib.env.ParallelEnvAdapter` (``observation``,
``state`` = global state ++ one-hot agent id) plus, with the shield, ``action_mask`` from
:class:`stlmarl.rllib.shield_connector.ShieldConnector`. The actor maps ``observation`` to logits
and adds ``log(action_mask)`` (clamped to the smallest float, so a masked action has probability
0 but no NaN appears) in exploration, inference *and* training, so PPO's ratio and entropy are
computed under the mask the sampler used. The critic reads ``state`` (``central_critic=True``,
MAPPO) or the agent's own ``observation`` (``False``: independent PPO). On env runners
(``inference_only``) the critic is not built.

``model_config`` keys (defaults in :data:`DEFAULTS`): ``actor_hidden``, ``critic_hidden`` (layer
widths), ``activation`` (``tanh`` or ``relu``), ``central_critic``. An RNN option comes later.

How to use (RLlib's own PPO learner trains it)::

    RLModuleSpec(module_class=MaskedActorCritic, model_config={"actor_hidden": [64, 64]})
"""

from __future__ import annotations

import dataclasses
from typing import Any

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
from .shield_connector import ACTION_MASK

DEFAULTS: dict[str, Any] = {
    "actor_hidden": (64, 64),
    "critic_hidden": (128, 128),
    "activation": "tanh",
    "central_critic": True,
}
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
_RLLIB_MODEL_KEYS = frozenset(f.name for f in dataclasses.fields(DefaultModelConfig))


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str, out_gain: float) -> nn.Sequential:
    """An MLP with orthogonal init (gain sqrt(2) inside, ``out_gain`` on the last layer)."""
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layer = nn.Linear(width, h)
        nn.init.orthogonal_(layer.weight, gain=2**0.5)
        nn.init.zeros_(layer.bias)
        layers += [layer, _ACTIVATIONS[activation]()]
        width = h
    head = nn.Linear(width, n_out)
    nn.init.orthogonal_(head.weight, gain=out_gain)
    nn.init.zeros_(head.bias)
    return nn.Sequential(*layers, head)


class MaskedActorCritic(TorchRLModule, ValueFunctionAPI, InferenceOnlyAPI):
    """Actor-critic with action masking and an optional centralized critic (see the module doc)."""

    @override(RLModule)
    def setup(self) -> None:
        config = {**DEFAULTS, **(self.model_config or {})}
        # RLlib merges its own DefaultModelConfig keys in (vf_share_layers, ...): not ours to check
        unknown = sorted(set(config) - set(DEFAULTS) - _RLLIB_MODEL_KEYS)
        if unknown:
            raise ValueError(f"unknown model_config key(s) {unknown}; allowed: {sorted(DEFAULTS)}")
        if config["activation"] not in _ACTIVATIONS:
            raise ValueError(f"model_config 'activation' must be one of {sorted(_ACTIVATIONS)}")
        space = self.observation_space
        if OBSERVATION not in getattr(space, "spaces", {}):
            raise ValueError(f"observations must be dicts with {OBSERVATION!r} (ParallelEnvAdapter); got {space}")
        self.central_critic = bool(config["central_critic"])
        critic_key = STATE if self.central_critic else OBSERVATION
        if critic_key not in space.spaces:
            raise ValueError(f"a central critic needs {STATE!r} in the observations (critic_state=True)")
        self._critic_key = critic_key
        n_actions = self.action_space.n
        self.actor = mlp(
            space[OBSERVATION].shape[0], tuple(config["actor_hidden"]), n_actions, config["activation"], 0.01
        )
        self.critic = mlp(space[critic_key].shape[0], tuple(config["critic_hidden"]), 1, config["activation"], 1.0)

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["critic"]

    def _logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        logits = self.actor(obs[OBSERVATION])
        mask = obs.get(ACTION_MASK)
        if mask is not None:
            logits = logits + torch.clamp(torch.log(mask), min=FLOAT_MIN)
        return logits

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return {Columns.ACTION_DIST_INPUTS: self._logits(batch[Columns.OBS])}

    @override(ValueFunctionAPI)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        return self.critic(batch[Columns.OBS][self._critic_key]).squeeze(-1)
