"""Synchronous advantage actor-critic (MAA2C) on RLlib's PPO extension points.

RLlib 2.61 has no A2C (it left for rllib_contrib in Ray 2.9-2.11). MAA2C is PPO's data path with
A2C's update, so it is built as RLlib builds algorithms, from PPO's classes:

- :class:`A2CConfig` (a ``PPOConfig``): ``num_epochs=1`` and ``minibatch_size=None``, so each
  training iteration is exactly one gradient step on the whole on-policy batch (RLlib's
  ``MiniBatchDummyIterator``; ``minibatch_size=train_batch_size`` would not be: module rows count
  agent steps plus one bootstrap row per episode chunk, so it cycles several minibatches). No KL
  term. ``rollout_fragment_length`` is A2C's n (each chunk's returns are bootstrapped at its end)
  and ``lambda_`` the GAE weight: ``lambda_=1.0`` (PPOConfig's default) gives plain n-step
  returns; the platform passes ``PPOSettings`` (``lambda_=0.95``, ``rollout_fragment_length``
  ``"auto"``: the batch split over the env runners' sub-envs, 64 steps with the defaults).
- :class:`A2CTorchLearner` (a ``PPOTorchLearner``): the loss ``-(logp * A) + c_v (V - V_target)^2
  - c_e H``, a mean over the rows with ``loss_mask`` true: no ratio, no clipping of the policy or
  of the value error (PPO clamps the squared error at ``vf_clip_param``, which zeroes the
  gradient of large errors). The module is the one MAPPO uses
  (:class:`~stlmarl.rllib.mappo.MaskedActorCritic`: masked logits, centralized critic).
- Advantages are standardized over the ``loss_mask`` rows only (:class:`LossMaskedGAE`). RLlib's
  ``GeneralAdvantageEstimation`` standardizes over every row of a module, including the one
  phantom bootstrap row per episode chunk whose advantage is arbitrary (ray issue #57989); with
  A2C's short chunks that is a large share of the rows.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.algorithms.ppo.ppo import LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.annotations import override
from ray.rllib.utils.torch_utils import explained_variance

from .lean import LeanTorchLearner

#: the least standard deviation advantages are divided by (RLlib's GAE uses the same)
MIN_STD = 1e-4


def standardize_over_loss_mask(advantages: torch.Tensor, loss_mask: torch.Tensor | None) -> torch.Tensor:
    """``(A - mean) / max(std, MIN_STD)`` with mean and std over the rows where ``loss_mask`` is
    true (all rows without a mask); the other rows are set to 0 (they enter no loss)."""
    valid = torch.ones_like(advantages, dtype=torch.bool) if loss_mask is None else loss_mask.bool()
    if not valid.any():
        return torch.zeros_like(advantages)
    rows = advantages[valid]
    std = rows.std(unbiased=False) if rows.numel() > 1 else torch.zeros((), device=rows.device)
    out = (advantages - rows.mean()) / torch.clamp(std, min=MIN_STD)
    return torch.where(valid, out, torch.zeros_like(out))


class LossMaskedGAE(GeneralAdvantageEstimation):
    """RLlib's GAE, then the advantages standardized again over the ``loss_mask`` rows only.

    RLlib's piece standardizes over all rows, ``A' = (A - m) / s``. Standardizing ``A'`` over the
    valid rows gives exactly ``A`` standardized over the valid rows (standardization undoes any
    affine map), so the phantom bootstrap rows no longer shift or scale the real ones."""

    @override(GeneralAdvantageEstimation)
    def __call__(self, *, rl_module, episodes, batch: dict[str, Any], **kwargs):
        batch = super().__call__(rl_module=rl_module, episodes=episodes, batch=batch, **kwargs)
        for module_batch in batch.values():
            if Postprocessing.ADVANTAGES in module_batch:
                module_batch[Postprocessing.ADVANTAGES] = standardize_over_loss_mask(
                    module_batch[Postprocessing.ADVANTAGES], module_batch.get(Columns.LOSS_MASK)
                )
        return batch


class A2CTorchLearner(LeanTorchLearner, PPOTorchLearner):
    """PPO's learner with A2C's loss and :class:`LossMaskedGAE` (see the module docstring), and
    the lean update (:mod:`.lean`)."""

    @override(PPOTorchLearner)
    def build(self) -> None:
        super().build()
        pipeline = self._learner_connector
        if pipeline is not None and self.config.add_default_connectors_to_learner_pipeline:
            pipeline.insert_after(
                GeneralAdvantageEstimation, LossMaskedGAE(gamma=self.config.gamma, lambda_=self.config.lambda_)
            )
            pipeline.remove(GeneralAdvantageEstimation)

    @override(PPOTorchLearner)
    def compute_loss_for_module(self, *, module_id, config: PPOConfig, batch: dict[str, Any], fwd_out) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        mask = batch.get(Columns.LOSS_MASK)
        if mask is None:
            mean = torch.mean
        else:
            mask = mask.bool()
            count = torch.clamp(mask.sum(), min=1)

            def mean(values: torch.Tensor) -> torch.Tensor:
                return torch.sum(values[mask]) / count

        dist = module.get_train_action_dist_cls().from_logits(fwd_out[Columns.ACTION_DIST_INPUTS])
        logp = dist.logp(batch[Columns.ACTIONS])
        entropy = dist.entropy()
        advantages = batch[Postprocessing.ADVANTAGES]
        values = module.compute_values(batch, embeddings=fwd_out.get(Columns.EMBEDDINGS))
        value_error = torch.pow(values - batch[Postprocessing.VALUE_TARGETS], 2.0)
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        policy_loss = -(logp * advantages)
        total = mean(policy_loss + config.vf_loss_coeff * value_error - entropy_coeff * entropy)
        self.metrics.log_dict(
            {
                POLICY_LOSS_KEY: mean(policy_loss),
                VF_LOSS_KEY: mean(value_error),
                ENTROPY_KEY: mean(entropy),
                LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY: explained_variance(batch[Postprocessing.VALUE_TARGETS], values),
            },
            key=module_id,
            window=1,
        )
        return total


class A2CConfig(PPOConfig):
    """PPO's config with A2C's defaults: one step on the whole batch, no KL term."""

    def __init__(self, algo_class: type | None = None):
        super().__init__(algo_class=algo_class or A2C)
        self.num_epochs = 1
        self.minibatch_size = None
        self.use_kl_loss = False

    @override(PPOConfig)
    def get_default_learner_class(self) -> type:
        if self.framework_str != "torch":
            raise ValueError(f"MAA2C is written for torch, not {self.framework_str!r}")
        return A2CTorchLearner

    @override(PPOConfig)
    def validate(self) -> None:
        super().validate()
        if self.num_epochs != 1 or self.minibatch_size is not None:
            self._value_error(
                f"A2C takes one gradient step on the whole batch: num_epochs must be 1 and minibatch_size None "
                f"(got num_epochs={self.num_epochs}, minibatch_size={self.minibatch_size})"
            )
        if self.use_kl_loss:
            self._value_error("A2C has no KL term: use_kl_loss must be False")


class A2C(PPO):
    """MAA2C: PPO's training step (sample, one learner update, sync weights) with A2C's learner."""

    @classmethod
    @override(PPO)
    def get_default_config(cls) -> A2CConfig:
        return A2CConfig()
