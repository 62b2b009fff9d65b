"""The MLP actor and its categorical action distribution in numpy, for the batched sampler's
inference.

At a sampler's sizes (a few dozen rows, 64 x 64 layers) a torch forward pass costs several times
its arithmetic: the dispatcher, the module calls and RLlib's distribution objects, all cold
again at every vector step after the env and the shield have run. :class:`NumpyActor` computes
:class:`~stlmarl.rllib.mappo.MaskedActorCritic`'s masked logits from views of the module's own
weights (a weight sync is seen at once), and :func:`sample_actions` / :func:`greedy_actions`
are RLlib's ``TorchCategorical`` on them: the sampled action, its log-probability (log-softmax
of the logits) and, greedy, the arg-max with log-probability 0 as ``TorchDeterministic`` gives.

The logits equal torch's to float32 rounding (a few 1e-9 on the MLP's outputs), not bit for
bit, so a greedy row whose two best logits are within :data:`TIE_GAP` is left to the caller
(:func:`greedy_actions` returns which) to decide in torch: greedy actions are then exactly
torch's (``tests/rllib/test_numpy_policy.py``). Exploration draws from the runner's own numpy
generator instead of torch's global one: the same distribution, other samples.
"""

from __future__ import annotations

import numpy as np
from ray.rllib.utils.torch_utils import FLOAT_MIN
from torch import nn

#: greedy rows whose best two logits are closer than this may order differently in torch
TIE_GAP = 1e-6

_ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x, out: np.maximum(x, 0.0, out=out)}


class NumpyActor:
    """An ``nn.Sequential`` of ``Linear`` and ``Tanh`` / ``ReLU`` layers as numpy arrays (views
    of its parameters), plus the action mask as ``MaskedActorCritic`` adds it:
    ``logits + max(log(mask), FLOAT_MIN)``."""

    def __init__(self, actor: nn.Sequential):
        self._layers: list = []
        for layer in actor:
            if isinstance(layer, nn.Linear):
                weight, bias = layer.weight.detach().numpy(), layer.bias.detach().numpy()
                self._layers.append((weight.T, bias))
            elif type(layer) in _ACTIVATIONS:
                self._layers.append(_ACTIVATIONS[type(layer)])
            else:
                raise TypeError(f"NumpyActor runs Linear, Tanh and ReLU layers, not {type(layer).__name__}")

    def logits(self, observations: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        """Masked logits ``float32 [B, A]`` of ``observations`` ``[B, n_in]`` under ``mask``
        ``[B, A]`` (1 allowed, 0 masked; None: no mask)."""
        x = np.array(observations, dtype=np.float32)  # a copy: the activations work in place
        for layer in self._layers:
            if isinstance(layer, tuple):
                weight_t, bias = layer
                x = x @ weight_t
                x += bias
            else:
                layer(x, out=x)
        if mask is not None:
            with np.errstate(divide="ignore"):
                x += np.maximum(np.log(np.asarray(mask, dtype=np.float32)), np.float32(FLOAT_MIN))
        return x


def log_softmax(logits: np.ndarray) -> np.ndarray:
    """``logits - logsumexp(logits)`` over the last axis (float32), as torch's ``Categorical``
    normalizes them."""
    top = logits.max(axis=-1, keepdims=True)
    shifted = logits - top
    return shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))


def sample_actions(logits: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One action per row of ``logits`` ``[B, A]`` drawn from softmax(logits) (inverse CDF; an
    action of probability 0 is never drawn), and its log-probability: ``int64 [B]``, ``float32 [B]``."""
    logp_all = log_softmax(logits)
    cumulative = np.cumsum(np.exp(logp_all), axis=-1)
    draw = (1.0 - rng.random(len(logits)))[:, None] * cumulative[:, -1:]  # in (0, total]
    actions = np.minimum((cumulative < draw).sum(axis=-1), logits.shape[-1] - 1).astype(np.int64)
    return actions, logp_all[np.arange(len(actions)), actions]


def greedy_actions(logits: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arg-max of each row ``int64 [B]``, its log-probability as ``TorchDeterministic``
    gives it (zeros, ``int64``), and ``bool [B]``: the rows whose best two logits are within
    :data:`TIE_GAP` (their arg-max may differ under torch's rounding)."""
    actions = np.argmax(logits, axis=-1).astype(np.int64)
    if logits.shape[-1] < 2:
        return actions, np.zeros_like(actions), np.zeros(len(actions), dtype=bool)
    best_two = np.partition(logits, -2, axis=-1)[:, -2:]
    close = best_two[:, 1] - best_two[:, 0] < TIE_GAP
    return actions, np.zeros_like(actions), close
