"""A leaner torch learner update: the same math as RLlib's, fewer tensor calls per minibatch.

With our small networks (two 64- and two 128-unit layers) a minibatch's forward and backward pass
costs about as much as RLlib's bookkeeping around it: a ``torch.isfinite`` per parameter tensor,
twice, a norm per tensor for the clip, and Adam's per-tensor loop. :class:`LeanTorchLearner` (a
mixin before a ``TorchLearner`` subclass) does the same with torch's multi-tensor (``foreach``)
kernels:

- Adam with ``foreach=True`` (torch's multi-tensor implementation of the same update);
- the clip by global norm as RLlib's ``clip_gradients`` computes it (each tensor's 2-norm with
  inf/NaN mapped as RLlib maps them, the norm of those, the coefficient
  ``clip / max(norm + 1e-6, clip)`` capped at 1), the norms and the scaling in one call each;
- the optimizer stepped once every gradient is known finite from one norm per tensor in one call;
  a gradient with NaN or inf goes to RLlib's own ``apply_gradients`` (its warnings, its zeroing).

What RLlib's update does besides (the learner connector, the minibatch iterator, the loss's
metrics) is unchanged; ``bench.training_throughput --compare sampler`` prints the learner's time
beside its torch floor.
"""

from __future__ import annotations

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner

_BIG = 10e8  # what RLlib's compute_global_norm maps +-inf norms to


def clip_by_global_norm(gradients: dict, *, grad_clip: float | None = None, grad_clip_by: str = "global_norm"):
    """RLlib's ``clip_gradients`` for ``grad_clip_by="global_norm"`` (the others: RLlib's own),
    in place; returns the global norm."""
    from ray.rllib.utils.torch_utils import clip_gradients

    if grad_clip is None or grad_clip_by != "global_norm":
        return clip_gradients(gradients, grad_clip=grad_clip, grad_clip_by=grad_clip_by)
    grads = [g.detach() for g in gradients.values() if g is not None]
    if not grads:
        return torch.tensor(0.0)
    norms = torch.stack(torch._foreach_norm(grads, 2.0)).nan_to_num(neginf=-_BIG, posinf=_BIG)
    total = torch.linalg.vector_norm(norms, 2.0).nan_to_num(neginf=-_BIG, posinf=_BIG)
    coefficient = torch.clamp(grad_clip / torch.clamp(total + 1e-6, min=grad_clip), max=1.0)
    torch._foreach_mul_(grads, coefficient)
    return total


class LeanTorchLearner:
    """Mix in before a ``TorchLearner`` subclass (see the module doc)."""

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        params = self.get_parameters(self._module[module_id])
        self.register_optimizer(
            module_id=module_id,
            optimizer=torch.optim.Adam(params, foreach=True),
            params=params,
            lr_or_lr_schedule=config.lr,
        )

    def _get_clip_function(self):
        return clip_by_global_norm

    def apply_gradients(self, gradients_dict: dict) -> None:
        plain = self._grad_scalers is None and self._lr_scheduler_classes is None
        grads = [g for g in gradients_dict.values() if g is not None]
        if not plain or not grads or not bool(torch.isfinite(torch.stack(torch._foreach_norm(grads))).all()):
            return super().apply_gradients(gradients_dict)
        for pid, grad in gradients_dict.items():
            self._params[pid].grad = grad
        for module_id, optimizer_names in self._module_optimizers.items():
            for name in optimizer_names:
                self.get_optimizer(module_id, name).step()
        return None


class LeanPPOTorchLearner(LeanTorchLearner, PPOTorchLearner):
    """RLlib's PPO learner (MAPPO's), with the lean update."""
