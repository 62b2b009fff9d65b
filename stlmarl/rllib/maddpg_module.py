"""MADDPG's RLModule: a masked actor on the agent's observation, a centralized critic on the
global state and the joint action, and target copies of both.

- Actor: ``observation`` -> logits ``[B, A]``, plus ``log(action_mask)`` (the shield's mask, as
  :func:`~stlmarl.rllib.mappo.masked_logits`). Env runners sample ``Categorical(softmax(logits))``,
  which is exactly the hard Gumbel-softmax sample (the Gumbel-max trick): MADDPG's exploration by
  sampling its relaxed distribution. Greedy inference takes the arg-max. The learner relaxes the
  action with a straight-through Gumbel-softmax (:meth:`relaxed_action`).
- Critic: ``Q_i(state_i, a_1..a_N)``: ``state_i`` is the env's global state ++ agent ``i``'s
  one-hot id (:class:`~stlmarl.rllib.env.ParallelEnvAdapter`, so one shared critic still tells
  agents apart), the joint action a ``[B, N, A]`` one-hot (zeros for absent agents), flattened.
- Targets: ``target_actor`` and ``target_critic``, built with the module (so a checkpoint loads
  into a fresh module) and kept by the learner with Polyak averaging (RLlib's
  ``TargetNetworkAPI``). Env runners build the module ``inference_only``: actor only.

``model_config``: ``n_agents`` (required: the joint action's width), ``actor_hidden``,
``critic_hidden`` (default 64, 64: the paper's table), ``activation`` (``relu``).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812  (torch's own spelling)
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.utils import make_target_network
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, TargetNetworkAPI
from ray.rllib.core.rl_module.apis.target_network_api import TARGET_NETWORK_ACTION_DIST_INPUTS
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override
from torch import nn

from .env import OBSERVATION, STATE
from .mappo import _ACTIVATIONS, _RLLIB_MODEL_KEYS, masked_logits, mlp
from .shield_connector import ACTION_MASK

DEFAULTS: dict[str, Any] = {
    "n_agents": None,
    "actor_hidden": (64, 64),
    "critic_hidden": (64, 64),
    "activation": "relu",
}


class MADDPGModule(TorchRLModule, TargetNetworkAPI, InferenceOnlyAPI):
    """Actor, centralized critic and their targets (see the module doc)."""

    @override(RLModule)
    def setup(self) -> None:
        config = {**DEFAULTS, **(self.model_config or {})}
        unknown = sorted(set(config) - set(DEFAULTS) - _RLLIB_MODEL_KEYS)  # RLlib merges its own keys in
        if unknown:
            raise ValueError(f"unknown model_config key(s) {unknown}; allowed: {sorted(DEFAULTS)}")
        if not isinstance(config["n_agents"], int) or config["n_agents"] < 1:
            raise ValueError(f"model_config 'n_agents' must be a positive int, got {config['n_agents']!r}")
        if config["activation"] not in _ACTIVATIONS:
            raise ValueError(f"model_config 'activation' must be one of {sorted(_ACTIVATIONS)}")
        space = self.observation_space
        if OBSERVATION not in getattr(space, "spaces", {}) or STATE not in space.spaces:
            raise ValueError(f"observations must be dicts with {OBSERVATION!r} and {STATE!r}; got {space}")
        self.n_agents, self.n_actions = config["n_agents"], int(self.action_space.n)
        activation = config["activation"]
        self.actor = mlp(space[OBSERVATION].shape[0], tuple(config["actor_hidden"]), self.n_actions, activation, 0.01)
        if not self.inference_only:
            n_critic = space[STATE].shape[0] + self.n_agents * self.n_actions
            self.critic = mlp(n_critic, tuple(config["critic_hidden"]), 1, activation, 1.0)
            self.make_target_networks()

    @override(TargetNetworkAPI)
    def make_target_networks(self) -> None:
        self.target_actor = make_target_network(self.actor)
        self.target_critic = make_target_network(self.critic)

    @override(TargetNetworkAPI)
    def get_target_network_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [(self.actor, self.target_actor), (self.critic, self.target_critic)]

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["critic", "target_actor", "target_critic"]

    def logits(self, obs: torch.Tensor, mask: torch.Tensor | None, *, target: bool = False) -> torch.Tensor:
        """The (target) actor's masked logits ``[B, A]`` for observations ``[B, O]``."""
        return masked_logits((self.target_actor if target else self.actor)(obs), mask)

    def q(self, state: torch.Tensor, joint_actions: torch.Tensor, *, target: bool = False) -> torch.Tensor:
        """``Q(state, joint action)`` ``[B]``: ``state`` ``[B, S]``, ``joint_actions`` ``[B, N, A]``."""
        x = torch.cat([state, joint_actions.flatten(1)], dim=-1)
        return (self.target_critic if target else self.critic)(x).squeeze(-1)

    def q_frozen(self, state: torch.Tensor, joint_actions: torch.Tensor) -> torch.Tensor:
        """:meth:`q` with the critic's parameters detached: the actor's loss differentiates
        through the joint action only, never into the critic."""
        params = {name: p.detach() for name, p in self.critic.named_parameters()}
        x = torch.cat([state, joint_actions.flatten(1)], dim=-1)
        return torch.func.functional_call(self.critic, params, (x,)).squeeze(-1)

    @staticmethod
    def relaxed_action(logits: torch.Tensor) -> torch.Tensor:
        """A straight-through Gumbel-softmax sample ``[B, A]``: one-hot forward, the relaxed
        gradient backward (a masked logit gives its action probability 0, so it is never drawn)."""
        return F.gumbel_softmax(logits, tau=1.0, hard=True)

    @staticmethod
    def greedy_action(logits: torch.Tensor) -> torch.Tensor:
        """The deterministic action, one-hot ``[B, A]``: the arg-max of the masked logits."""
        return F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        return {Columns.ACTION_DIST_INPUTS: self.logits(obs[OBSERVATION], obs.get(ACTION_MASK))}

    @override(RLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        # the learner reads the replayed joint rows itself (stlmarl.rllib.maddpg)
        return {}

    @override(TargetNetworkAPI)
    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        obs = batch[Columns.OBS]
        return {TARGET_NETWORK_ACTION_DIST_INPUTS: self.logits(obs[OBSERVATION], obs.get(ACTION_MASK), target=True)}
