"""Oracles for the compiled observation, state and bookkeeping kernels: the plain numpy
versions they replaced (the definitions, written with array operations)."""

from __future__ import annotations

import numpy as np

from envs.traffic_jam.scene import ACCEL_SCALE, OBS_BOUND, OBSTACLE_FEATURES, POSITION_SCALE, SPEED_SCALE, Snapshot


def _kinematics(snap: Snapshot, index: np.ndarray) -> np.ndarray:
    """[k, 8]: x, y relative to p_road, velocity, acceleration, cos/sin heading; scaled."""
    direction = np.stack([np.cos(snap.heading[index]), np.sin(snap.heading[index])], axis=-1)
    rel = (snap.position[index] - snap.p_road) / POSITION_SCALE
    vel = snap.speed[index, None] * direction / SPEED_SCALE
    acc = snap.acceleration[index, None] * direction / ACCEL_SCALE
    return np.concatenate([rel, vel, acc, direction], axis=-1)


def observations(snap: Snapshot, obstacles_observed: int) -> np.ndarray:
    """[N, obs] float32, one row per agent (the paper's list).

    Row layout: own kinematics (x, y relative to p_road, vx, vy, ax, ay, cos h, sin h) and
    wait / duration; for every other agent in agent order (skipping itself): present, its
    kinematics relative to the ego (dx, dy, dvx, dvy), its ax, ay, cos h, sin h; the
    ``obstacles_observed`` nearest broken-down vehicles: present, dx, dy; the destination dx, dy.
    Positions / 100 m, speeds / 20 m/s, accelerations / 5 m/s^2; absent entries are zeros.
    """
    n = snap.n_agents
    kin = _kinematics(snap, np.arange(n))  # [N, 8]
    own = np.concatenate([kin, (snap.wait / snap.duration)[:, None]], axis=1)

    pairs = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=int).reshape(n, n - 1)
    rel = kin[pairs, :4] - kin[:, None, :4]  # dx, dy, dvx, dvy
    present = snap.active[pairs][..., None].astype(np.float64)
    others = present * np.concatenate([np.ones_like(present), rel, kin[pairs, 4:]], axis=-1)

    obstacles = np.flatnonzero(~snap.is_agent)
    obst = np.zeros((n, obstacles_observed, OBSTACLE_FEATURES))
    if obstacles.size and obstacles_observed:
        d = (snap.position[obstacles][None] - snap.position[:n, None]) / POSITION_SCALE  # [N, O, 2]
        order = np.argsort(np.hypot(d[..., 0], d[..., 1]), axis=1)[:, :obstacles_observed]
        k = order.shape[1]
        obst[:, :k, 0] = 1.0
        obst[:, :k, 1:] = np.take_along_axis(d, order[..., None], axis=1)

    dest = (snap.destination - snap.position[:n]) / POSITION_SCALE
    obs = np.concatenate([own, others.reshape(n, -1), obst.reshape(n, -1), dest], axis=1)
    obs[~snap.active[:n]] = 0.0
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def waiting(snap: Snapshot, wait_zone: float, wait_speed: float) -> np.ndarray:
    """[N] bool: the agent stands (slower than ``wait_speed``) in the ``wait_zone`` metres
    before the narrow road. The wait counter advances on these steps only."""
    n = snap.n_agents
    behind = snap.p_road[0] - snap.position[:n, 0]
    return snap.active[:n] & ~snap.crashed[:n] & (behind >= 0) & (behind <= wait_zone) & (snap.speed[:n] < wait_speed)


def global_state(snap: Snapshot) -> np.ndarray:
    """[state] float32 for a centralized critic: per agent its kinematics (as in
    :func:`observations`), active, crashed, wait / duration and destination offset; the
    obstacles' positions relative to p_road; the elapsed fraction of the episode."""
    n = snap.n_agents
    kin = _kinematics(snap, np.arange(n))
    flags = np.stack([snap.active[:n], snap.crashed[:n], snap.wait / snap.duration], axis=1).astype(np.float64)
    dest = (snap.destination - snap.position[:n]) / POSITION_SCALE
    agents = np.concatenate([kin, flags, dest], axis=1)
    agents[~snap.active[:n], :8] = 0.0
    obstacles = (snap.position[~snap.is_agent] - snap.p_road) / POSITION_SCALE
    state = np.concatenate([agents.ravel(), obstacles.ravel(), [snap.step / snap.duration]])
    return np.clip(state, -OBS_BOUND, OBS_BOUND).astype(np.float32)
