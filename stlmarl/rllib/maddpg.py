"""MADDPG (Lowe et al. 2017) for discrete actions on RLlib 2.61's extension points.

RLlib dropped MADDPG (to rllib_contrib, Ray 2.9-2.11). It is built here as RLlib builds its own
off-policy algorithms (DQN's ``_training_step_new_api_stack`` is the pattern):

- :class:`MADDPGConfig` (an ``AlgorithmConfig``) with MADDPG's hyper-parameters;
- :class:`MADDPG` (an ``Algorithm``): each iteration samples episode chunks from the env runners
  (the STL callback has already written its reward into them, the shield connector its masks),
  joins them by env step into the :class:`~stlmarl.rllib.joint_replay.JointReplayBuffer`, runs
  one learner update per ``env_steps_per_update`` env steps sampled (after
  ``learning_starts``), and pushes the new actor weights to the env runners;
- :class:`MADDPGTorchLearner`: the losses, one Adam per actor and per critic, and Polyak
  averaging of the targets after every update;
- the module: :class:`~stlmarl.rllib.maddpg_module.MADDPGModule`.

The joint action (the central difficulty: RLlib batches per module) is solved by joining before
the buffer: every replayed row carries the joint action taken at its env step and every agent's
next observation (:mod:`~stlmarl.rllib.joint_replay`), so the learner computes agent ``i``'s
losses from its own module's batch plus the other modules' target actors.

Losses, for agent ``i`` on a row (``B`` rows per agent and update, one draw of env steps shared
by all agents, as the original)::

    y        = r_i + gamma * (1 - terminated_i) * Q'_i(s'_i, mu'_1(o'_1), ..., mu'_N(o'_N))
    L_critic = mean (Q_i(s_i, a_1..a_N) - y)^2
    L_actor  = -mean Q_i(s_i, a_1..a~_i..a_N) + c * mean(raw logits_i^2)

``mu'_j`` is agent ``j``'s target actor, deterministic: the arg-max of its logits under the mask of
the next step (zeros for an agent no longer there); ``a~_i`` the straight-through Gumbel-softmax
sample of agent ``i``'s masked logits; the other agents' actions are the replayed ones. The
actor's loss goes through the critic with its parameters detached, the critic's through the
replayed actions only, so one backward pass gives each optimizer exactly its own gradient.
``c`` is the original's logit regularizer (``actor_regularization``, 1e-3).

Not kept in checkpoints: the replay buffer (a resumed run refills it; updates wait until it holds
a batch).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812  (torch's own spelling)
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig, NotProvided
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.core.learner.utils import update_target_network
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    ENV_RUNNER_SAMPLING_TIMER,
    LEARNER_RESULTS,
    LEARNER_UPDATE_TIMER,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_TARGET_UPDATES,
    SYNCH_WORKER_WEIGHTS_TIMER,
    TIMERS,
)

from .joint_replay import JointReplayBuffer
from .maddpg_module import MADDPGModule
from .mappo import masked_logits
from .settings import MADDPGSettings

CRITIC_LOSS, ACTOR_LOSS, Q_MEAN, TARGET_MEAN = "critic_loss", "actor_loss", "q_mean", "q_target_mean"


class MADDPGConfig(AlgorithmConfig):
    """MADDPG's settings; the defaults are :class:`~stlmarl.rllib.settings.MADDPGSettings`' (the
    paper's table and, where it is silent, the original code's), taken from there.
    ``train_batch_size_per_learner`` is the number of rows per agent and update."""

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or MADDPG)
        defaults = MADDPGSettings()
        for key, value in defaults.training_kwargs().items():
            setattr(self, key, value)
        self.grad_clip_by = "global_norm"
        self.agent_modules: dict[str, str] = {}  # agent id -> its module id, in the env's agent order
        self.rollout_fragment_length = defaults.rollout_fragment_length

    @override(AlgorithmConfig)
    def training(
        self,
        *,
        actor_lr: float = NotProvided,
        critic_lr: float = NotProvided,
        tau: float = NotProvided,
        buffer_capacity: int = NotProvided,
        learning_starts: int = NotProvided,
        env_steps_per_update: int = NotProvided,
        actor_regularization: float = NotProvided,
        agent_modules: dict[str, str] = NotProvided,
        **kwargs,
    ) -> MADDPGConfig:
        super().training(**kwargs)
        given = {
            "actor_lr": actor_lr,
            "critic_lr": critic_lr,
            "tau": tau,
            "buffer_capacity": buffer_capacity,
            "learning_starts": learning_starts,
            "env_steps_per_update": env_steps_per_update,
            "actor_regularization": actor_regularization,
            "agent_modules": dict(agent_modules) if agent_modules is not NotProvided else NotProvided,
        }
        for name, value in given.items():
            if value is not NotProvided:
                setattr(self, name, value)
        return self

    @override(AlgorithmConfig)
    def get_default_learner_class(self) -> type:
        if self.framework_str != "torch":
            raise ValueError(f"MADDPG is written for torch, not {self.framework_str!r}")
        return MADDPGTorchLearner

    @override(AlgorithmConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=MADDPGModule)

    @override(AlgorithmConfig)
    def validate(self) -> None:
        super().validate()
        if not 0.0 < self.tau <= 1.0:
            self._value_error(f"tau must be in (0, 1], got {self.tau}")
        for name in ("buffer_capacity", "env_steps_per_update", "train_batch_size_per_learner"):
            if int(getattr(self, name)) < 1:
                self._value_error(f"{name} must be at least 1, got {getattr(self, name)}")
        if not self.agent_modules:
            self._value_error("agent_modules must map each agent to its module (in the env's agent order)")
        unknown = sorted(set(self.agent_modules.values()) - set(self.policies))
        if unknown:
            self._value_error(f"agent_modules name modules {unknown} that are not policies ({sorted(self.policies)})")


class MADDPGTorchLearner(TorchLearner):
    """MADDPG's losses over all modules at once (they need each other's target actors), an Adam
    for each actor and each critic, Polyak averaging after every update (see the module doc)."""

    @override(TorchLearner)
    def configure_optimizers_for_module(self, module_id: str, config: MADDPGConfig = None) -> None:
        module = self.module[module_id].unwrapped()
        for name, net, lr in (("critic", module.critic, config.critic_lr), ("actor", module.actor, config.actor_lr)):
            params = self.get_parameters(net)
            self.register_optimizer(
                module_id=module_id,
                optimizer_name=name,
                optimizer=torch.optim.Adam(params),
                params=params,
                lr_or_lr_schedule=lr,
            )

    @override(TorchLearner)
    def compute_losses(self, *, fwd_out: dict, batch: dict) -> dict[str, torch.Tensor]:
        config: MADDPGConfig = self.config
        agent_modules = list(config.agent_modules.values())
        modules = {mid: self.module[mid].unwrapped() for mid in set(agent_modules)}
        by_agent = [modules[mid] for mid in agent_modules]  # agent j's module, for its target actor
        losses = {}
        for module_id, rows in batch.items():
            terms = maddpg_losses(rows, modules[module_id], by_agent, config)
            losses[module_id] = terms[CRITIC_LOSS] + terms[ACTOR_LOSS]
            self.metrics.log_dict({k: v.detach().mean() for k, v in terms.items()}, key=module_id, window=1)
        return losses

    @override(TorchLearner)
    def compute_loss_for_module(self, *, module_id: str, config: Any, batch: dict, fwd_out: dict) -> torch.Tensor:
        raise NotImplementedError("MADDPG computes all modules' losses together (compute_losses)")

    @override(TorchLearner)
    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        for module_id, module in self.module.items():
            for main_net, target_net in module.unwrapped().get_target_network_pairs():
                update_target_network(main_net=main_net, target_net=target_net, tau=self.config.tau)
            self.metrics.log_value((module_id, NUM_TARGET_UPDATES), 1, reduce="lifetime_sum")


def maddpg_losses(
    rows: dict[str, torch.Tensor], module: MADDPGModule, agent_modules: Sequence[MADDPGModule], config: MADDPGConfig
) -> dict[str, torch.Tensor]:
    """The critic's and the actor's loss on the rows of ``module`` (see the module doc), with
    ``Q`` and its target ``y`` (``[B]``) for logging; ``agent_modules[j]``: agent ``j``'s module."""
    with torch.no_grad():
        y = critic_target(rows, module, agent_modules, gamma=config.gamma)
    q = module.q(rows["state"], rows["joint_actions"])
    raw = module.actor(rows["obs"])
    own = module.relaxed_action(masked_logits(raw, rows["mask"]))
    joint = replace_own_action(rows["joint_actions"], rows["agent_index"], own)
    actor_loss = -module.q_frozen(rows["state"], joint).mean() + config.actor_regularization * raw.pow(2).mean()
    return {CRITIC_LOSS: torch.mean((q - y) ** 2), ACTOR_LOSS: actor_loss, Q_MEAN: q, TARGET_MEAN: y}


def critic_target(
    rows: dict[str, torch.Tensor], module: MADDPGModule, agent_modules: Sequence[MADDPGModule], *, gamma: float
) -> torch.Tensor:
    """``y = r + gamma (1 - terminated) Q'(s', mu'_1(o'_1), ..., mu'_N(o'_N))`` ``[B]`` for the rows
    of ``module``; ``agent_modules[j]`` is agent ``j``'s module (its target actor picks its next
    action, greedy under the next mask; zeros where agent ``j`` is gone)."""
    next_actions = []
    for j, other in enumerate(agent_modules):
        logits = other.logits(rows["next_obs_all"][:, j], rows["next_mask_all"][:, j], target=True)
        next_actions.append(other.greedy_action(logits) * rows["next_present"][:, j, None])
    q_next = module.q(rows["next_state"], torch.stack(next_actions, dim=1), target=True)
    return rows["rewards"] + gamma * (1.0 - rows["terminateds"]) * q_next


def replace_own_action(joint_actions: torch.Tensor, agent_index: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
    """The joint action ``[B, N, A]`` with row ``b``'s slot ``agent_index[b]`` set to ``own[b]``."""
    slot = F.one_hot(agent_index.long(), joint_actions.shape[1]).to(joint_actions.dtype).unsqueeze(-1)
    return joint_actions * (1.0 - slot) + slot * own.unsqueeze(1)


class MADDPG(Algorithm):
    """Sample, join by env step, replay, update, sync (see the module doc)."""

    @classmethod
    @override(Algorithm)
    def get_default_config(cls) -> MADDPGConfig:
        return MADDPGConfig()

    @override(Algorithm)
    def setup(self, config: MADDPGConfig) -> None:
        super().setup(config)
        agents = self.config.agent_modules
        action_space = self.spaces[next(iter(agents.values()))][1]
        self.replay = JointReplayBuffer(
            self.config.buffer_capacity, list(agents), int(action_space.n), seed=self.config.seed or 0
        )
        self._update_credit = 0.0  # learner updates owed to the env steps sampled

    @override(Algorithm)
    def training_step(self) -> None:
        config: MADDPGConfig = self.config
        with self.metrics.log_time((TIMERS, ENV_RUNNER_SAMPLING_TIMER)):
            episodes, runner_results = synchronous_parallel_sample(
                worker_set=self.env_runner_group,
                concat=True,
                sample_timeout_s=config.sample_timeout_s,
                _uses_new_env_runners=True,
                _return_metrics=True,
            )
        self.metrics.aggregate(runner_results, key=ENV_RUNNER_RESULTS)
        added = self.replay.add_episodes(episodes)
        lifetime = self.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0)
        if lifetime < config.learning_starts or len(self.replay) < config.train_batch_size_per_learner:
            return
        self._update_credit += added / config.env_steps_per_update
        updates, self._update_credit = int(self._update_credit), self._update_credit % 1.0
        for _ in range(updates):
            rows = self.replay.sample(config.train_batch_size_per_learner, list(config.agent_modules.values()))
            batch = MultiAgentBatch(
                {mid: SampleBatch(cols) for mid, cols in rows.items()}, env_steps=config.train_batch_size_per_learner
            )
            with self.metrics.log_time((TIMERS, LEARNER_UPDATE_TIMER)):
                results = self.learner_group.update(batch=batch, timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: lifetime})
            self.metrics.aggregate(results, key=LEARNER_RESULTS)
        if updates:
            with self.metrics.log_time((TIMERS, SYNCH_WORKER_WEIGHTS_TIMER)):
                self.env_runner_group.sync_weights(
                    from_worker_or_learner_group=self.learner_group,
                    policies=sorted(set(config.agent_modules.values())),
                    inference_only=True,
                )
