"""mpe2's particle physics compiled (numba): the world step of the compiled backend
(:mod:`.compiled`) and of a batch of envs (:mod:`.batched`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOG2 = math.log(2.0)
#: mpe2's discrete actions: 0 stay, 1 -x, 2 +x, 3 -y, 4 +y; its push times this sensitivity
PUSH = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
SENSITIVITY = 5.0


@njit(cache=True)
def _logaddexp(x: float, y: float) -> float:
    """numpy's ``logaddexp`` (its scalar algorithm)."""
    if x == y:
        return x + LOG2
    tmp = x - y
    if tmp > 0:
        return x + math.log1p(math.exp(-tmp))
    if tmp <= 0:
        return y + math.log1p(math.exp(tmp))
    return tmp  # NaN


@njit(cache=True)
def world_step(  # noqa: PLR0917
    position: np.ndarray,
    velocity: np.ndarray,
    control: np.ndarray,
    sizes: np.ndarray,
    mass: float,
    dt: float,
    damping: float,
    contact_force: float,
    contact_margin: float,
) -> None:
    """mpe2's ``World.step`` for N colliding, movable agents in each of E envs: ``[E, N, 2]``
    positions, velocities (updated in place) and control forces (one env: ``position[None]``
    and so on); ``sizes`` ``[N]``."""
    n = position.shape[1]
    k = contact_margin
    for e in range(position.shape[0]):
        p, v = position[e], velocity[e]
        force = control[e].copy()
        for a in range(n):
            for b in range(a + 1, n):
                dx = p[a, 0] - p[b, 0]
                dy = p[a, 1] - p[b, 1]
                dist = math.sqrt(dx * dx + dy * dy)
                penetration = _logaddexp(0.0, -(dist - (sizes[a] + sizes[b])) / k) * k
                fx = contact_force * dx / dist * penetration
                fy = contact_force * dy / dist * penetration
                force[a, 0] += fx
                force[a, 1] += fy
                force[b, 0] -= fx
                force[b, 1] -= fy
        for i in range(n):
            for d in range(2):
                p[i, d] += v[i, d] * dt
                v[i, d] = v[i, d] * (1 - damping) + (force[i, d] / mass) * dt
