"""The shield's inner loops for Traffic-jam, compiled with numba.

A shield pass predicts every agent's every action (a few dozen vehicle-steps of highway-env's
controllers and bicycle model) and finds each agent's leaders in three lanes. That is a few
thousand scalar operations on arrays of a few dozen entries, where each numpy call costs far
more than its arithmetic: as numpy, one pass took about 1 ms, as these loops it takes a few
tens of microseconds (``bench/shield_overhead.py``). The arithmetic is highway-env's, step for
step (``tests/envs/test_traffic_jam_model.py`` checks the prediction against the simulator).

All arrays are 1-D (a flattened batch) or 2-D ``[B, V]`` and C-contiguous; the callers in
:mod:`.model` and :mod:`.scene` reshape. Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from numba import njit

KP_A, KP_HEADING, KP_LATERAL = ControlledVehicle.KP_A, ControlledVehicle.KP_HEADING, ControlledVehicle.KP_LATERAL
MAX_STEERING = ControlledVehicle.MAX_STEERING_ANGLE
HALF_LENGTH = Vehicle.LENGTH / 2
MAX_SPEED = Vehicle.MAX_SPEED


@njit(cache=True)
def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


@njit(cache=True)
def _not_zero(x: float, eps: float = 1e-2) -> float:
    """highway_env.utils.not_zero."""
    if abs(x) > eps:
        return x
    return eps if x >= 0 else -eps


@njit(cache=True)
def control(y, heading, speed, target_speed, lane_y, brake_limit, accel_limit):
    """One frame of the controllers of ``envs.traffic_jam.core.AgentVehicle``: (acceleration
    [m/s^2], steering [rad]). ``ControlledVehicle.steering_control`` on a straight lane (heading
    0) and ``AgentVehicle.speed_control`` (P-controller bounded by the limits; target 0 = full
    braking)."""
    speed_nz = _not_zero(speed)
    lateral_speed = -KP_LATERAL * (y - lane_y)
    heading_command = math.asin(_clip(lateral_speed / speed_nz, -1.0, 1.0))
    heading_ref = _clip(heading_command, -math.pi / 4, math.pi / 4)
    heading_rate = KP_HEADING * (((heading_ref - heading) + math.pi) % (2 * math.pi) - math.pi)
    slip = math.asin(_clip(HALF_LENGTH / speed_nz * heading_rate, -1.0, 1.0))
    steering = _clip(math.atan(2 * math.tan(slip)), -MAX_STEERING, MAX_STEERING)
    if target_speed <= 0.0:
        accel = -brake_limit if speed > 0.0 else 0.0
    else:
        accel = _clip(KP_A * (target_speed - speed), -brake_limit, accel_limit)
    return accel, steering


class Params(NamedTuple):
    """The model's constants, as the kernels take them (built by ``TrafficJamModel``)."""

    frames: int  # simulation frames per env step
    dt: float  # [s] per frame
    brake_limit: float  # [m/s^2]
    accel_limit: float  # [m/s^2]
    max_speed: float  # [m/s] the highest target speed
    lanes_count: int
    stop_hold_speed: float  # [m/s]
    lane_left: int  # the discrete actions (envs.traffic_jam.core)
    lane_right: int
    brake: int
    throttle_levels: np.ndarray  # [m/s] target-speed changes of the actions after ``brake``


@njit(cache=True)
def target(action, deciding, target_lane, speed, target_speed, params):
    """``AgentVehicle.apply``: the controllers' (target speed, target lane) after ``action``
    (unchanged for a vehicle that is not ``deciding``)."""
    if not deciding:
        return target_speed, target_lane
    if action == params.lane_left:
        target_lane = max(target_lane - 1, 0)
    elif action == params.lane_right:
        target_lane = min(target_lane + 1, params.lanes_count - 1)
    if action == params.brake:
        target_speed = 0.0
    elif action > params.brake:
        target_speed = _clip(speed + params.throttle_levels[action - params.brake - 1], 0.0, params.max_speed)
    return target_speed, target_lane


@njit(cache=True)
def nominal_controls(y, heading, speed, target_lane, target_speed, deciding, actions, lane_width, params):
    """The first frame's (acceleration, steering) ``[P, N, 2]`` of the agents for each joint
    action ``actions[p]`` (``[P, N]``) in one scene (agent arrays ``[N]``)."""
    p, n = actions.shape
    out = np.empty((p, n, 2))
    for row in range(p):
        for i in range(n):
            speed_set, lane_set = target(
                actions[row, i], deciding[i], target_lane[i], speed[i], target_speed[i], params
            )
            out[row, i, 0], out[row, i, 1] = control(
                y[i], heading[i], speed[i], speed_set, lane_set * lane_width, params.brake_limit, params.accel_limit
            )
    return out


@njit(cache=True)
def predict(
    position, heading, speed, acceleration, lane, target_lane, target_speed, active, crashed, deciding,
    actions, overrides, include_current, lane_width, params,
):  # fmt: skip
    """Every scene one env step later under each joint action, agents only (obstacles stand).

    Scenes: ``position`` ``[E, V, 2]``, the rest ``[E, V]``; ``deciding`` ``[E, N]``; joint
    actions ``actions`` ``[P, N]``; ``overrides`` ``[P, N, 2]`` (acceleration, steering) replace
    the controllers for the whole step (NaN: none; only deciding agents). Per vehicle and frame:
    the controllers, ``Vehicle.clip_actions`` (a crashed vehicle brakes to a stop, straight; speed
    capped), the kinematic bicycle step of ``Vehicle.step``, ``AgentVehicle``'s stop hold.

    Returns ``[E, R, V]`` arrays (``[E, R, V, 2]`` position), ``R = P`` (+1 with the scene as it
    is in row 0 when ``include_current``): position, heading, speed, acceleration (the last
    frame's; 0 off the road), lane (the nearest lane centre), target_lane, target_speed,
    active, crashed.
    """
    e, v = speed.shape
    p, n = actions.shape
    first = 1 if include_current else 0
    rows = p + first
    out_position = np.empty((e, rows, v, 2))
    out_heading, out_speed, out_accel = np.empty((e, rows, v)), np.empty((e, rows, v)), np.empty((e, rows, v))
    out_lane, out_target_lane = np.empty((e, rows, v), np.int64), np.empty((e, rows, v), np.int64)
    out_target_speed = np.empty((e, rows, v))
    out_active, out_crashed = np.empty((e, rows, v), np.bool_), np.empty((e, rows, v), np.bool_)
    for env in range(e):
        for row in range(rows):  # everything as it is; the agents' entries are overwritten below
            out_position[env, row] = position[env]
            out_heading[env, row], out_speed[env, row] = heading[env], speed[env]
            out_accel[env, row], out_lane[env, row] = acceleration[env], lane[env]
            out_target_lane[env, row], out_target_speed[env, row] = target_lane[env], target_speed[env]
            out_active[env, row], out_crashed[env, row] = active[env], crashed[env]
        for row in range(first, rows):
            for i in range(n):
                action, moving = actions[row - first, i], active[env, i]
                speed_set, lane_set = target(
                    action, deciding[env, i], target_lane[env, i], speed[env, i], target_speed[env, i], params
                )
                override_accel, override_steering = overrides[row - first, i, 0], overrides[row - first, i, 1]
                free = not deciding[env, i] or math.isnan(override_accel)
                x, y = position[env, i, 0], position[env, i, 1]
                h, vk = heading[env, i], speed[env, i]
                hold = moving and speed_set <= 0.0
                accel = 0.0
                for _ in range(params.frames):
                    if free:
                        accel, steering = control(
                            y, h, vk, speed_set, lane_set * lane_width, params.brake_limit, params.accel_limit
                        )
                    else:
                        accel, steering = override_accel, override_steering
                    if crashed[env, i]:
                        accel, steering = -vk, 0.0
                    if vk > MAX_SPEED:
                        accel = min(accel, MAX_SPEED - vk)
                    if moving:
                        beta = math.atan(0.5 * math.tan(steering))
                        step = vk * params.dt
                        x = x + step * math.cos(h + beta)
                        y = y + step * math.sin(h + beta)
                        h = h + step * math.sin(beta) / HALF_LENGTH
                        vk = vk + accel * params.dt
                    if hold and vk < params.stop_hold_speed:
                        vk = 0.0
                out_position[env, row, i, 0], out_position[env, row, i, 1] = x, y
                out_heading[env, row, i], out_speed[env, row, i] = h, vk
                out_accel[env, row, i] = accel if moving else 0.0
                out_target_lane[env, row, i], out_target_speed[env, row, i] = lane_set, speed_set
                if moving:
                    best = np.inf
                    for index in range(params.lanes_count):
                        gap = abs(y - index * lane_width)
                        if gap < best:
                            best, out_lane[env, row, i] = gap, index
    return (
        out_position, out_heading, out_speed, out_accel, out_lane, out_target_lane, out_target_speed,
        out_active, out_crashed,
    )  # fmt: skip


@njit(cache=True)
def leaders(
    position, heading, speed, lane, target_lane, active, length, width, n_agents, brake_limit, offsets,
):  # fmt: skip
    """The binding leader of each agent in each lane offset (see ``scene.leaders`` for the rule).

    ``position``: ``[B, V, 2]``, ``heading`` ... ``active``: ``[B, V]``; ``length``, ``width``:
    ``[V]``; ``offsets``: ``[3]`` lane offsets. Returns the box distance ``[B, 3, N]`` (+inf: no
    leader) and the leader's speed (0: none); NaN in both where a candidate's distance is NaN (a
    scene that cannot be judged).
    """
    batch, v = speed.shape
    x, y = position[:, :, 0], position[:, :, 1]
    dist = np.full((batch, offsets.size, n_agents), np.inf)
    lead_speed = np.zeros((batch, offsets.size, n_agents))
    hx, hy = np.empty(v), np.empty(v)
    for b in range(batch):
        for j in range(v):  # half extents of the heading-rotated boxes
            cos, sin = abs(math.cos(heading[b, j])), abs(math.sin(heading[b, j]))
            hx[j] = length[j] / 2 * cos + width[j] / 2 * sin
            hy[j] = length[j] / 2 * sin + width[j] / 2 * cos
        for i in range(n_agents):
            rear_edge = x[b, i] - hx[i]
            ego_low, ego_high = min(lane[b, i], target_lane[b, i]), max(lane[b, i], target_lane[b, i])
            for k in range(offsets.size):
                best, pick, unknown = np.inf, -1, False
                for j in range(v):
                    if j == i or not active[b, j] or x[b, j] + hx[j] - rear_edge <= 0:
                        continue
                    low, high = min(lane[b, j], target_lane[b, j]), max(lane[b, j], target_lane[b, j])
                    if low > ego_high + offsets[k] or high < ego_low + offsets[k]:
                        continue
                    dx = max(abs(x[b, j] - x[b, i]) - hx[j] - hx[i], 0.0)
                    dy = max(abs(y[b, j] - y[b, i]) - hy[j] - hy[i], 0.0)
                    box = math.hypot(dx, dy)
                    margin = box - max(speed[b, i] ** 2 - speed[b, j] ** 2, 0.0) / (2 * brake_limit)
                    if math.isnan(margin):
                        unknown = True
                    elif margin < best:
                        best, pick = margin, j
                if unknown:
                    dist[b, k, i], lead_speed[b, k, i] = np.nan, np.nan
                elif pick >= 0:
                    dx = max(abs(x[b, pick] - x[b, i]) - hx[pick] - hx[i], 0.0)
                    dy = max(abs(y[b, pick] - y[b, i]) - hy[pick] - hy[i], 0.0)
                    dist[b, k, i], lead_speed[b, k, i] = math.hypot(dx, dy), speed[b, pick]
    return dist, lead_speed
