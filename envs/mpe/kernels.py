"""The coasting capsules' geometry, compiled with numba: pairwise segment distances, closest
points and the dividing lines between agents (:mod:`.model` explains what they are for).

For a handful of agents each numpy call costs far more than its arithmetic: as numpy, the
pairwise closest points took about 0.4 ms a step, more than mpe2's whole step; these loops take
a few microseconds. All functions here call only each other (numba's on-disk cache is per file).
Arrays are C-contiguous float64: positions and velocities ``[N, 2]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _closest_on_segment(px, py, ax, ay, bx, by):
    """The point of segment [a, b] nearest p."""
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0
    if length2 > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / length2, 0.0), 1.0)
    return ax + t * dx, ay + t * dy


@njit(cache=True)
def _cross(ux, uy, vx, vy):
    return ux * vy - uy * vx


@njit(cache=True)
def segment_closest(a0x, a0y, a1x, a1y, b0x, b0y, b1x, b1y):
    """Distance between segments [a0, a1] and [b0, b1], and a pair of closest points
    ``(d, cax, cay, cbx, cby)``; crossing segments give 0 and their crossing point twice."""
    d1 = _cross(a1x - a0x, a1y - a0y, b0x - a0x, b0y - a0y)
    d2 = _cross(a1x - a0x, a1y - a0y, b1x - a0x, b1y - a0y)
    d3 = _cross(b1x - b0x, b1y - b0y, a0x - b0x, a0y - b0y)
    d4 = _cross(b1x - b0x, b1y - b0y, a1x - b0x, a1y - b0y)
    if d1 * d2 < 0.0 and d3 * d4 < 0.0:  # proper crossing
        t = d3 / (d3 - d4)
        x, y = a0x + t * (a1x - a0x), a0y + t * (a1y - a0y)
        return 0.0, x, y, x, y
    best, cax, cay, cbx, cby = math.inf, 0.0, 0.0, 0.0, 0.0
    for k in range(4):  # end point to segment: the closest pair is one of these four
        if k == 0:
            px, py = a0x, a0y
            qx, qy = _closest_on_segment(a0x, a0y, b0x, b0y, b1x, b1y)
        elif k == 1:
            px, py = a1x, a1y
            qx, qy = _closest_on_segment(a1x, a1y, b0x, b0y, b1x, b1y)
        elif k == 2:
            qx, qy = b0x, b0y
            px, py = _closest_on_segment(b0x, b0y, a0x, a0y, a1x, a1y)
        else:
            qx, qy = b1x, b1y
            px, py = _closest_on_segment(b1x, b1y, a0x, a0y, a1x, a1y)
        d = math.hypot(qx - px, qy - py)
        if d < best:
            best, cax, cay, cbx, cby = d, px, py, qx, qy
    return best, cax, cay, cbx, cby


@njit(cache=True)
def dividing_lines(position, velocity, coast):
    """Per pair of agents: the distance between their capsules ``[N, N]`` (+inf on the
    diagonal), the unit normal from ``i``'s closest point toward ``j``'s ``[N, N, 2]`` and the
    line's offset ``n_ij . midpoint`` ``[N, N]``. Capsules that touch get the direction between
    the agents (the x axis where they coincide)."""
    n = position.shape[0]
    gaps = np.full((n, n), np.inf)
    normals = np.zeros((n, n, 2))
    offsets = np.zeros((n, n))
    for i in range(n):
        a0x, a0y = position[i, 0], position[i, 1]
        a1x, a1y = a0x + coast * velocity[i, 0], a0y + coast * velocity[i, 1]
        for j in range(i + 1, n):
            b0x, b0y = position[j, 0], position[j, 1]
            b1x, b1y = b0x + coast * velocity[j, 0], b0y + coast * velocity[j, 1]
            d, cax, cay, cbx, cby = segment_closest(a0x, a0y, a1x, a1y, b0x, b0y, b1x, b1y)
            nx, ny = cbx - cax, cby - cay
            if d <= 1e-12:
                nx, ny = b0x - a0x, b0y - a0y
            norm = math.hypot(nx, ny)
            if norm > 1e-12:
                nx, ny = nx / norm, ny / norm
            else:
                nx, ny = 1.0, 0.0
            offset = nx * (cax + cbx) / 2 + ny * (cay + cby) / 2
            gaps[i, j] = gaps[j, i] = d
            normals[i, j, 0], normals[i, j, 1] = nx, ny
            normals[j, i, 0], normals[j, i, 1] = -nx, -ny
            offsets[i, j], offsets[j, i] = offset, -offset
    return gaps, normals, offsets
