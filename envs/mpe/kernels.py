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
def _store_line(gaps, normals, offsets, i, j, d, cax, cay, cbx, cby, apart_x, apart_y):
    """Pair ``(i, j)``'s gap ``d`` and the line through the midpoint of its closest points
    ``ca``, ``cb`` (normal from ``ca`` to ``cb``; where the sets touch, along ``apart``, the
    direction between the agents; the x axis where that vanishes too), both ways round."""
    nx, ny = cbx - cax, cby - cay
    if d <= 1e-12:
        nx, ny = apart_x, apart_y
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
            _store_line(gaps, normals, offsets, i, j, d, cax, cay, cbx, cby, b0x - a0x, b0y - a0y)
    return gaps, normals, offsets


#: the most vertices a braking path may have (its steps of braking, the start and the coasting
#: end): each braking step cuts the speed by more than the damping does, so from any speed below
#: 10^6 a path has far fewer
MAX_PATH = 64


@njit(cache=True)
def braking_path(px, py, vx, vy, dt, keep, push, mass, out):
    """The braking backup's path from position ``p`` and velocity ``v``, from the next step on,
    into ``out`` ``[MAX_PATH, 2]``; returns its number of vertices.

    Each step the backup takes, of staying and the four axis pushes (force ``push`` along -x, +x,
    -y, +y: mpe2's Discrete(5) order), the one that leaves the least speed, ``v' = keep v +
    push e / mass dt`` (ties: the lower action), while the position moves ``p' = p + v dt``. Once
    staying is best it stays best (the speed only shrinks), and the agent coasts along the
    segment ``p -> p + v dt / (1 - keep)``. Vertices: the next position ``p + v dt`` (whatever the
    action now), the position after each braking step, the coasting segment's far end; every
    position from the next step on lies in their convex hull. The current position is not on
    it: the step that led here kept it safe."""
    count = 0
    out[0, 0], out[0, 1] = px, py
    while True:
        wx, wy = keep * vx, keep * vy
        step = push / mass * dt
        # |w + step e|^2 = |w|^2 + 2 step w.e + step^2: best along the larger component, against it
        if abs(wx) >= abs(wy):
            big, on_x = abs(wx), True
        else:
            big, on_x = abs(wy), False
        if 2.0 * big <= step or count + 2 >= MAX_PATH:
            break
        px, py = px + vx * dt, py + vy * dt
        force_x = -push if (on_x and wx > 0) else (push if on_x else 0.0)
        force_y = 0.0 if on_x else (-push if wy > 0 else push)
        vx, vy = keep * vx + force_x / mass * dt, keep * vy + force_y / mass * dt
        count += 1
        out[count, 0], out[count, 1] = px, py
    if count + 2 >= MAX_PATH:
        raise ValueError("a braking path longer than MAX_PATH vertices: a speed far above any mpe2 reaches")
    reach = dt / (1.0 - keep)
    out[count + 1, 0], out[count + 1, 1] = px + reach * vx, py + reach * vy
    if count == 0:  # coasting from now: the next position is on the segment, dt along it
        out[0, 0], out[0, 1] = px + vx * dt, py + vy * dt
        return 2
    for k in range(count + 1):  # from the next position on: the first braking step's
        out[k, 0], out[k, 1] = out[k + 1, 0], out[k + 1, 1]
    return count + 1


@njit(cache=True)
def _chain_push(out, m, least, px, py):
    """One step of the monotone chain: drop the chain's last points (keeping ``least - 1``)
    while they do not turn left toward ``p``, then append ``p``; returns the new length."""
    while m >= least and _cross(out[m - 1, 0] - out[m - 2, 0], out[m - 1, 1] - out[m - 2, 1],
                                px - out[m - 2, 0], py - out[m - 2, 1]) <= 0.0:  # fmt: skip
        m -= 1
    out[m, 0], out[m, 1] = px, py
    return m + 1


@njit(cache=True)
def _hull(points, count, out):
    """The convex hull of ``points[:count]`` (Andrew's monotone chain) into ``out``,
    counter-clockwise; returns its number of vertices (1 for a point, 2 for a segment)."""
    pts = points[:count].copy()
    for i in range(1, count):  # insertion sort, by x then y (a few points)
        j = i
        while j > 0 and (pts[j - 1, 0] > pts[j, 0] or (pts[j - 1, 0] == pts[j, 0] and pts[j - 1, 1] > pts[j, 1])):
            tx, ty = pts[j - 1, 0], pts[j - 1, 1]
            pts[j - 1, 0], pts[j - 1, 1] = pts[j, 0], pts[j, 1]
            pts[j, 0], pts[j, 1] = tx, ty
            j -= 1
    m = 0
    for i in range(count):  # lower hull
        m = _chain_push(out, m, 2, pts[i, 0], pts[i, 1])
    lower = m + 1
    for i in range(count - 2, -1, -1):  # upper hull
        m = _chain_push(out, m, lower, pts[i, 0], pts[i, 1])
    if m > 1:
        m -= 1  # the last point is the first
    if m == 2 and out[0, 0] == out[1, 0] and out[0, 1] == out[1, 1]:
        m = 1
    return m


@njit(cache=True)
def _inside(px, py, hull, m):
    """Whether ``p`` lies in the counter-clockwise convex polygon ``hull[:m]`` (``m >= 3``)."""
    for k in range(m):
        ax, ay = hull[k, 0], hull[k, 1]
        bx, by = hull[(k + 1) % m, 0], hull[(k + 1) % m, 1]
        if _cross(bx - ax, by - ay, px - ax, py - ay) < 0.0:
            return False
    return True


@njit(cache=True)
def hull_closest(ha, ma, hb, mb):
    """Distance between the convex polygons ``ha[:ma]`` and ``hb[:mb]`` (counter-clockwise; 1 or 2
    vertices: a point or a segment) and a pair of closest points ``(d, cax, cay, cbx, cby)``; 0
    where they meet or one holds the other."""
    best, cax, cay, cbx, cby = math.inf, 0.0, 0.0, 0.0, 0.0
    edges_a = 1 if ma <= 2 else ma
    edges_b = 1 if mb <= 2 else mb
    for k in range(edges_a):
        a0x, a0y = ha[k, 0], ha[k, 1]
        a1x, a1y = ha[(k + 1) % ma, 0], ha[(k + 1) % ma, 1]
        for q in range(edges_b):
            b0x, b0y = hb[q, 0], hb[q, 1]
            b1x, b1y = hb[(q + 1) % mb, 0], hb[(q + 1) % mb, 1]
            d, x0, y0, x1, y1 = segment_closest(a0x, a0y, a1x, a1y, b0x, b0y, b1x, b1y)
            if d < best:
                best, cax, cay, cbx, cby = d, x0, y0, x1, y1
    if best > 0.0 and (
        (ma >= 3 and _inside(hb[0, 0], hb[0, 1], ha, ma)) or (mb >= 3 and _inside(ha[0, 0], ha[0, 1], hb, mb))
    ):
        return 0.0, ha[0, 0], ha[0, 1], hb[0, 0], hb[0, 1]
    return best, cax, cay, cbx, cby


@njit(cache=True)
def braking_lines(position, velocity, dt, keep, push, mass):
    """:func:`dividing_lines` for the braking backup: per pair, the distance between the convex
    hulls of the agents' braking paths (:func:`braking_path`), the unit normal from ``i``'s
    closest point toward ``j``'s and the offset of the line through their midpoint."""
    n = position.shape[0]
    gaps = np.full((n, n), np.inf)
    normals = np.zeros((n, n, 2))
    offsets = np.zeros((n, n))
    path = np.empty((MAX_PATH, 2))
    hulls = np.empty((n, 2 * MAX_PATH, 2))  # the monotone chain's scratch: up to twice the points
    sizes = np.empty(n, dtype=np.int64)
    for i in range(n):
        count = braking_path(position[i, 0], position[i, 1], velocity[i, 0], velocity[i, 1], dt, keep, push, mass, path)
        sizes[i] = _hull(path, count, hulls[i])
    for i in range(n):
        for j in range(i + 1, n):
            d, cax, cay, cbx, cby = hull_closest(hulls[i], sizes[i], hulls[j], sizes[j])
            apart_x, apart_y = position[j, 0] - position[i, 0], position[j, 1] - position[i, 1]
            _store_line(gaps, normals, offsets, i, j, d, cax, cay, cbx, cby, apart_x, apart_y)
    return gaps, normals, offsets


@njit(cache=True)
def braking_room(position, velocity, normals, offsets, dt, keep, push, mass):
    """Each agent's least room to the given dividing lines along its braking path, ``[B, N]``
    for scenes ``[B, N, 2]`` and lines ``[B, N, N, 2]``, ``[B, N, N]``: ``min_j (m_ij - max_x
    n_ij . x)`` over the path's vertices ``x``; +inf alone."""
    batch, n = position.shape[0], position.shape[1]
    room = np.full((batch, n), np.inf)
    path = np.empty((MAX_PATH, 2))
    for b in range(batch):
        for i in range(n):
            count = braking_path(
                position[b, i, 0], position[b, i, 1], velocity[b, i, 0], velocity[b, i, 1], dt, keep, push, mass, path
            )
            for j in range(n):
                if j == i:
                    continue
                nx, ny = normals[b, i, j, 0], normals[b, i, j, 1]
                reach = -math.inf
                for k in range(count):
                    reach = max(reach, nx * path[k, 0] + ny * path[k, 1])
                room[b, i] = min(room[b, i], offsets[b, i, j] - reach)
    return room


@njit(cache=True)
def batch_lines(position, velocity, brake, coast, dt, keep, push, mass):
    """The dividing lines of every scene of ``[E, N, 2]`` positions and velocities:
    :func:`braking_lines` (``brake``; its ``dt``, ``keep``, ``push``, ``mass``) or
    :func:`dividing_lines` (``coast``) per env; gaps ``[E, N, N]``, normals ``[E, N, N, 2]``,
    offsets ``[E, N, N]``."""
    e, n = position.shape[0], position.shape[1]
    gaps = np.empty((e, n, n))
    normals = np.empty((e, n, n, 2))
    offsets = np.empty((e, n, n))
    for k in range(e):
        if brake:
            g, m, o = braking_lines(position[k], velocity[k], dt, keep, push, mass)
        else:
            g, m, o = dividing_lines(position[k], velocity[k], coast)
        gaps[k], normals[k], offsets[k] = g, m, o
    return gaps, normals, offsets
