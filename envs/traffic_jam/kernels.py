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
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from numba import njit

from .config import BRAKE, LANE_LEFT, LANE_RIGHT, STOP_HOLD_SPEED, road_length

KP_A, KP_HEADING, KP_LATERAL = ControlledVehicle.KP_A, ControlledVehicle.KP_HEADING, ControlledVehicle.KP_LATERAL
MAX_STEERING = ControlledVehicle.MAX_STEERING_ANGLE
HALF_LENGTH = Vehicle.LENGTH / 2
MAX_SPEED, MIN_SPEED = Vehicle.MAX_SPEED, Vehicle.MIN_SPEED
VEHICLE_LENGTH = AbstractLane.VEHICLE_LENGTH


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
    road_length: float  # [m] the lanes' length (the road ends there)
    stop_hold_speed: float  # [m/s]
    lane_left: int  # the discrete actions (envs.traffic_jam.core)
    lane_right: int
    brake: int
    throttle_levels: np.ndarray  # [m/s] target-speed changes of the actions after ``brake``


@njit(cache=True)
def reachable(lane_index, x, y, lane_width, params):
    """``StraightLane.is_reachable_from`` on our straight road: within two lane widths sideways,
    on the road lengthwise (highway-env refuses a lane change to a farther lane)."""
    lateral = y - lane_index * lane_width
    return abs(lateral) <= 2 * lane_width and 0 <= x < params.road_length + VEHICLE_LENGTH


def params(config: Mapping) -> Params:
    """The kernels' constants for a validated Traffic-jam config."""
    return Params(
        frames=int(config["simulation_frequency"] // config["policy_frequency"]),
        dt=1.0 / config["simulation_frequency"],
        brake_limit=float(config["brake_limit"]),
        accel_limit=float(config["accel_limit"]),
        max_speed=float(config["max_speed"]),
        lanes_count=int(config["lanes_count"]),
        road_length=road_length(config),
        stop_hold_speed=STOP_HOLD_SPEED,
        lane_left=LANE_LEFT,
        lane_right=LANE_RIGHT,
        brake=BRAKE,
        throttle_levels=np.asarray(config["throttle_levels"], dtype=np.float64),
    )


@njit(cache=True)
def target(action, deciding, target_lane, speed, target_speed, x, y, lane_width, params):
    """``AgentVehicle.apply``: the controllers' (target speed, target lane) after ``action``
    (unchanged for a vehicle that is not ``deciding``); a lane change only to a reachable lane."""
    if not deciding:
        return target_speed, target_lane
    if action in (params.lane_left, params.lane_right):
        step = -1 if action == params.lane_left else 1
        candidate = min(max(target_lane + step, 0), params.lanes_count - 1)
        if reachable(candidate, x, y, lane_width, params):
            target_lane = candidate
    if action == params.brake:
        target_speed = 0.0
    elif action > params.brake:
        target_speed = _clip(speed + params.throttle_levels[action - params.brake - 1], 0.0, params.max_speed)
    return target_speed, target_lane


@njit(cache=True)
def clip_actions(accel, steering, speed, crashed):
    """``Vehicle.clip_actions``: a crashed vehicle brakes to a stop, straight; speed capped."""
    if crashed:
        steering = 0.0
        accel = -1.0 * speed
    if speed > MAX_SPEED:
        accel = min(accel, 1.0 * (MAX_SPEED - speed))
    elif speed < MIN_SPEED:
        accel = max(accel, 1.0 * (MIN_SPEED - speed))
    return accel, steering


@njit(cache=True)
def bicycle(x, y, heading, speed, accel, steering, dt):
    """``Vehicle.step``'s kinematic bicycle update (its operations in its order), without the
    collision impact: the new (x, y, heading, speed)."""
    beta = math.atan(1 / 2 * math.tan(steering))
    x_new = x + speed * math.cos(heading + beta) * dt
    y_new = y + speed * math.sin(heading + beta) * dt
    heading_new = heading + speed * math.sin(beta) / HALF_LENGTH * dt
    return x_new, y_new, heading_new, speed + accel * dt


@njit(cache=True)
def frame(x, y, heading, speed, accel, steering, crashed, hold, params):
    """One simulation frame of an agent on the road, for the controls (accel, steering) its
    controllers (or an override) chose: ``Vehicle.clip_actions``, the bicycle step and
    ``AgentVehicle``'s stop hold (``hold``: its target speed is 0). Returns (x, y, heading,
    speed) and the (acceleration, steering) applied."""
    accel, steering = clip_actions(accel, steering, speed, crashed)
    x, y, heading, speed = bicycle(x, y, heading, speed, accel, steering, params.dt)
    if hold and speed < params.stop_hold_speed:
        speed = 0.0
    return x, y, heading, speed, accel, steering


@njit(cache=True)
def closest_lane(x, y, heading, lane_width, params):
    """``RoadNetwork.get_closest_lane_index(position, heading)`` on our straight road: the lane of
    least ``|lateral| + distance beyond the lane's ends + |heading|`` (first one on ties)."""
    angle = abs(((heading + math.pi) % (2 * math.pi)) - math.pi)
    best, pick = np.inf, 0
    for index in range(params.lanes_count):
        distance = abs(y - index * lane_width) + max(x - params.road_length, 0.0) + max(0.0 - x, 0.0) + angle
        if distance < best:
            best, pick = distance, index
    return pick


@njit(cache=True)
def nominal_controls(x, y, heading, speed, target_lane, target_speed, deciding, actions, lane_width, params):
    """The first frame's (acceleration, steering) ``[P, N, 2]`` of the agents for each joint
    action ``actions[p]`` (``[P, N]``) in one scene (agent arrays ``[N]``)."""
    p, n = actions.shape
    out = np.empty((p, n, 2))
    for row in range(p):
        for i in range(n):
            speed_set, lane_set = target(
                actions[row, i], deciding[i], target_lane[i], speed[i], target_speed[i], x[i], y[i], lane_width, params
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
                x, y = position[env, i, 0], position[env, i, 1]
                speed_set, lane_set = target(
                    action, deciding[env, i], target_lane[env, i], speed[env, i], target_speed[env, i], x, y,
                    lane_width, params,
                )  # fmt: skip
                override_accel, override_steering = overrides[row - first, i, 0], overrides[row - first, i, 1]
                free = not deciding[env, i] or math.isnan(override_accel)
                h, vk = heading[env, i], speed[env, i]
                hold = speed_set <= 0.0
                accel = 0.0
                if moving:
                    for _ in range(params.frames):
                        if free:
                            accel, steering = control(
                                y, h, vk, speed_set, lane_set * lane_width, params.brake_limit, params.accel_limit
                            )
                        else:
                            accel, steering = override_accel, override_steering
                        x, y, h, vk, accel, _ = frame(x, y, h, vk, accel, steering, crashed[env, i], hold, params)
                out_position[env, row, i, 0], out_position[env, row, i, 1] = x, y
                out_heading[env, row, i], out_speed[env, row, i] = h, vk
                out_accel[env, row, i] = accel if moving else 0.0
                out_target_lane[env, row, i], out_target_speed[env, row, i] = lane_set, speed_set
                if moving:
                    out_lane[env, row, i] = closest_lane(x, y, h, lane_width, params)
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
