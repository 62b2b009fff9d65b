"""Traffic-jam's scene features, compiled with numba: observations, the global state and the
episode bookkeeping, from numpy arrays of one or many scenes. They call no compiled function of
another file (see :mod:`.kernels` on numba's cache); the signals of the safety barriers (the
leaders of the safe-distance rule, the room to a broken-down car) are in :mod:`.kernels`, since
the shield's look ahead (:func:`.kernels.braking_lookahead`) computes them after every step it
predicts.
All arrays are C-contiguous; the callers in :mod:`.scene` and :mod:`.core` reshape.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------- observations and state
# (``scene.observations`` and ``scene.global_state`` document the layouts)


@njit(cache=True)
def _kinematics(position, heading, speed, acceleration, i, p_road, scales, out):
    """Vehicle ``i``'s x, y relative to p_road, velocity, acceleration, cos/sin heading, scaled,
    into ``out[:8]``; ``scales``: (position, speed, acceleration)."""
    c, s = math.cos(heading[i]), math.sin(heading[i])
    out[0] = (position[i, 0] - p_road[0]) / scales[0]
    out[1] = (position[i, 1] - p_road[1]) / scales[0]
    out[2], out[3] = speed[i] * c / scales[1], speed[i] * s / scales[1]
    out[4], out[5] = acceleration[i] * c / scales[2], acceleration[i] * s / scales[2]
    out[6], out[7] = c, s


@njit(cache=True)
def observations(
    position, heading, speed, acceleration, active, is_agent, wait, destination, p_road, duration,
    obstacles_observed, scales, bound,
):  # fmt: skip
    """``[N, obs]`` float32, one row per agent (layout: ``scene.observations``)."""
    n = destination.shape[0]
    obstacles = np.flatnonzero(~is_agent)
    size = 9 + 9 * (n - 1) + 3 * obstacles_observed + 2
    out = np.zeros((n, size), np.float32)
    kin = np.empty((n, 8))
    for i in range(n):
        _kinematics(position, heading, speed, acceleration, i, p_road, scales, kin[i])
    row = np.empty(size)
    distance = np.empty(obstacles.size)
    for i in range(n):
        if not active[i]:
            continue  # a row of zeros
        row[:] = 0.0
        row[:8] = kin[i]
        row[8] = wait[i] / duration
        col = 9
        for j in range(n):
            if j == i:
                continue
            if active[j]:
                row[col] = 1.0
                for k in range(4):
                    row[col + 1 + k] = kin[j, k] - kin[i, k]
                for k in range(4):
                    row[col + 5 + k] = kin[j, 4 + k]
            col += 9
        for k in range(obstacles.size):
            dx = (position[obstacles[k], 0] - position[i, 0]) / scales[0]
            dy = (position[obstacles[k], 1] - position[i, 1]) / scales[0]
            distance[k] = math.hypot(dx, dy)
        order = np.argsort(distance, kind="mergesort")  # nearest first; ties by index
        for k in range(min(obstacles_observed, obstacles.size)):
            o = obstacles[order[k]]
            row[col + 3 * k] = 1.0
            row[col + 3 * k + 1] = (position[o, 0] - position[i, 0]) / scales[0]
            row[col + 3 * k + 2] = (position[o, 1] - position[i, 1]) / scales[0]
        col += 3 * obstacles_observed
        row[col] = (destination[i, 0] - position[i, 0]) / scales[0]
        row[col + 1] = (destination[i, 1] - position[i, 1]) / scales[0]
        for k in range(size):
            out[i, k] = min(max(row[k], -bound), bound)
    return out


@njit(cache=True)
def global_state(
    position, heading, speed, acceleration, active, crashed, is_agent, wait, destination, p_road, step, duration,
    scales, bound,
):  # fmt: skip
    """``[state]`` float32 for a centralized critic (layout: ``scene.global_state``)."""
    n = destination.shape[0]
    obstacles = np.flatnonzero(~is_agent)
    out = np.empty(n * 13 + 2 * obstacles.size + 1, np.float32)
    kin = np.empty(8)
    for i in range(n):
        base = 13 * i
        _kinematics(position, heading, speed, acceleration, i, p_road, scales, kin)
        for k in range(8):
            out[base + k] = min(max(kin[k], -bound), bound) if active[i] else 0.0
        out[base + 8] = 1.0 if active[i] else 0.0
        out[base + 9] = 1.0 if crashed[i] else 0.0
        out[base + 10] = min(max(wait[i] / duration, -bound), bound)
        for k in range(2):
            out[base + 11 + k] = min(max((destination[i, k] - position[i, k]) / scales[0], -bound), bound)
    base = 13 * n
    for k in range(obstacles.size):
        for d in range(2):
            out[base + 2 * k + d] = min(max((position[obstacles[k], d] - p_road[d]) / scales[0], -bound), bound)
    out[-1] = min(max(step / duration, -bound), bound)
    return out


# ---------------------------------------------------------------------- episode bookkeeping


@njit(cache=True)
def update_agents(
    position, speed, vehicle_crashed, active, destination, p_road, done, crashed, arrived, wait, arrival_radius,
    road_end, wait_zone, wait_speed,
):  # fmt: skip
    """After a step: crashes, arrivals, leaving the road's end, the wait counter, in place on the
    agents' ``done``, ``crashed``, ``arrived`` (bool ``[N]``) and ``wait`` (int ``[N]``).

    An agent crashes when its vehicle did; one that is not done and not crashed arrives within
    ``arrival_radius`` [m] of its destination, or leaves past ``road_end`` [m]; every agent not
    done waits a step more when it stands (slower than ``wait_speed`` [m/s]) on the road within
    ``wait_zone`` metres behind the narrow road ``p_road``. Returns (newly crashed, newly done,
    leaving the road) ``[N]``.
    """
    n = destination.shape[0]
    newly_crashed, newly_done, leaving = np.zeros(n, np.bool_), np.zeros(n, np.bool_), np.zeros(n, np.bool_)
    for i in range(n):
        if done[i]:
            continue
        if vehicle_crashed[i] and not crashed[i]:
            newly_crashed[i] = crashed[i] = True
        dx, dy = position[i, 0] - destination[i, 0], position[i, 1] - destination[i, 1]
        here = not crashed[i] and math.sqrt(dx * dx + dy * dy) <= arrival_radius
        past_end = not crashed[i] and position[i, 0] > road_end
        arrived[i] = arrived[i] or here
        leaving[i] = here or past_end
        newly_done[i] = done[i] = crashed[i] or leaving[i]
        behind = p_road[0] - position[i, 0]
        standing = active[i] and not vehicle_crashed[i] and 0 <= behind <= wait_zone and speed[i] < wait_speed
        if standing and not done[i]:
            wait[i] += 1
    return newly_crashed, newly_done, leaving


@njit(cache=True)
def row_norms(d):
    """``[K]``: ``sqrt(x*x + y*y)`` of each row of ``d`` ``[K, 2]`` (numpy's norm, without its
    per-call overhead)."""
    out = np.empty(d.shape[0])
    for k in range(d.shape[0]):
        out[k] = math.sqrt(d[k, 0] * d[k, 0] + d[k, 1] * d[k, 1])
    return out
