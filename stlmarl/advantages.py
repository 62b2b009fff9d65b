"""GAE advantages split by where they come from: each reward term, and the critic.

PPO's advantage of step ``t`` (GAE, Schulman et al. 2016) is ``A_t = sum_k (g l)^k delta_{t+k}``
with ``delta_t = r_t + g V_{t+1} - V_t`` (``g``: gamma, ``l``: lambda). It is linear in the
rewards, so with ``r_t = sum_c r^c_t`` (an STL reward's formulas and its bias) it splits exactly::

    A_t = sum_c G^c_t + C_t,   G^c_t = sum_k (g l)^k r^c_{t+k},
                               C_t = sum_k (g l)^k (g V_{t+k+1} - V_{t+k})

``G^c`` is what term ``c`` contributes, ``C`` what the critic's values do. Over a batch of steps,
``Cov(G^c, A) / Var(A)`` is the share of the advantage's variance term ``c`` carries (the shares
of the terms and the critic add up to 1; a share may be negative when a term cancels another).
The policy gradient sees standardized advantages, so what moves the policy is the share, not
the scale.

Arrays are one agent's episode, steps ``0 .. T-1``; ``values`` has ``T + 1`` entries, the last
the value after the agent's last step (0 if its episode terminated, ``V`` of its final
observation if it was truncated), the convention of RLlib's ``compute_value_targets`` within one
episode chunk.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: the key of the critic's part :math:`C` in :func:`advantage_parts`
CRITIC = "critic"


def discounted_sums(x: np.ndarray, factor: float) -> np.ndarray:
    """``y_t = sum_k factor^k x_{t+k}`` over ``x`` ``[T]``."""
    out = np.empty(len(x), dtype=np.float64)
    running = 0.0
    for t in range(len(x) - 1, -1, -1):
        running = x[t] + factor * running
        out[t] = running
    return out


def gae(rewards: np.ndarray, values: np.ndarray, gamma: float, lambda_: float) -> np.ndarray:
    """GAE advantages ``[T]`` of one episode: ``rewards`` ``[T]``, ``values`` ``[T + 1]``."""
    rewards, values = np.asarray(rewards, dtype=np.float64), np.asarray(values, dtype=np.float64)
    _check(rewards, values)
    return discounted_sums(rewards + gamma * values[1:] - values[:-1], gamma * lambda_)


def advantage_parts(
    terms: Mapping[str, np.ndarray], values: np.ndarray, gamma: float, lambda_: float
) -> dict[str, np.ndarray]:
    """The split of the module doc: each reward term's ``G^c`` ``[T]`` and the critic's ``C``
    (:data:`CRITIC`); they sum to :func:`gae` of the summed rewards."""
    values = np.asarray(values, dtype=np.float64)
    factor = gamma * lambda_
    parts = {}
    for name, term in terms.items():
        reward = np.asarray(term, dtype=np.float64)
        _check(reward, values)
        parts[name] = discounted_sums(reward, factor)
    if CRITIC in parts:
        raise ValueError(f"a reward term may not be named {CRITIC!r}")
    parts[CRITIC] = discounted_sums(gamma * values[1:] - values[:-1], factor)
    return parts


def variance_shares(parts: Mapping[str, np.ndarray]) -> dict[str, float]:
    """``Cov(part, A) / Var(A)`` for each part (pooled steps ``[N]``), ``A`` their sum; NaN if
    ``A`` is constant."""
    total = sum(np.asarray(p, dtype=np.float64) for p in parts.values())
    centred = total - total.mean()
    variance = float(centred @ centred)
    if variance == 0.0:
        return {name: float("nan") for name in parts}
    return {name: float((np.asarray(p) - np.mean(p)) @ centred) / variance for name, p in parts.items()}


def explained_variance(targets: np.ndarray, values: np.ndarray) -> float:
    """``1 - Var(targets - values) / Var(targets)``: 1 a perfect critic, 0 one that predicts the
    mean, negative one worse than that (RLlib's ``vf_explained_var``)."""
    targets, values = np.asarray(targets, dtype=np.float64), np.asarray(values, dtype=np.float64)
    spread = targets.var()
    return float("nan") if spread == 0.0 else 1.0 - float((targets - values).var()) / spread


def _check(rewards: np.ndarray, values: np.ndarray) -> None:
    if rewards.ndim != 1 or values.shape != (len(rewards) + 1,):
        raise ValueError(f"rewards must be [T] and values [T + 1], got {list(rewards.shape)} and {list(values.shape)}")
