"""Traffic-jam's vehicle dynamics, compiled with numba: highway-env's controllers, kinematic
bicycle step, lane changes and collisions, for the shield's prediction (:func:`predict`) and
the compiled backend's scene step (:func:`simulate`, driven by :mod:`.engine`).

Every numba function that calls another one lives in this file: numba's on-disk cache
(``cache=True``) is invalidated when a function's own file changes, not when a function it calls
changes in another file (numba's documented limitation), so a split would let an edit here run
stale machine code there. Scene features that call nothing compiled are in :mod:`.scene_kernels`.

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
def advance(
    action, deciding, moving, crashed, x, y, heading, speed, target_lane, target_speed, override_accel,
    override_steering, lane_width, params,
):  # fmt: skip
    """One agent one env step (``params.frames`` frames): ``AgentVehicle.apply`` of ``action``
    (for a ``deciding`` agent), then per frame the controllers (or the override, NaN: none) and
    :func:`frame`. Returns (x, y, heading, speed, the last frame's acceleration (0 off the road),
    target lane, target speed, the nearest lane (-1 off the road: unchanged))."""
    speed_set, lane_set = target(action, deciding, target_lane, speed, target_speed, x, y, lane_width, params)
    free = not deciding or math.isnan(override_accel)
    hold = speed_set <= 0.0
    accel = 0.0
    if not moving:
        return x, y, heading, speed, 0.0, lane_set, speed_set, -1
    for _ in range(params.frames):
        if free:
            accel, steering = control(
                y, heading, speed, speed_set, lane_set * lane_width, params.brake_limit, params.accel_limit
            )
        else:
            accel, steering = override_accel, override_steering
        x, y, heading, speed, accel, _ = frame(x, y, heading, speed, accel, steering, crashed, hold, params)
    return x, y, heading, speed, accel, lane_set, speed_set, closest_lane(x, y, heading, lane_width, params)


@njit(cache=True)
def predict(
    position, heading, speed, acceleration, lane, target_lane, target_speed, active, crashed, deciding,
    actions, overrides, include_current, lane_width, params,
):  # fmt: skip
    """Every scene one env step later under each joint action, agents only (obstacles stand).

    Scenes: ``position`` ``[E, V, 2]``, the rest ``[E, V]``; ``deciding`` ``[E, N]``; joint
    actions ``actions`` ``[G, P, N]``; ``overrides`` ``[G, P, N, 2]`` (acceleration, steering)
    replace the controllers for the whole step (NaN: none; only deciding agents). ``G = 1``: every
    scene under the same ``P`` joint actions; ``G = E``: scene ``e`` under its own ``actions[e]``.
    Per vehicle and frame: the controllers, ``Vehicle.clip_actions`` (a crashed vehicle brakes to
    a stop, straight; speed capped), the kinematic bicycle step of ``Vehicle.step``, ``AgentVehicle``'s stop hold.
    An agent's step depends on its own state and action only, so within a scene each (agent,
    action) without an override is computed once and copied to the other rows that have it (the
    shield's candidate rows share most of them: every other agent brakes).

    Returns ``[E, R, V]`` arrays (``[E, R, V, 2]`` position), ``R = P`` (+1 with the scene as it
    is in row 0 when ``include_current``): position, heading, speed, acceleration (the last
    frame's; 0 off the road), lane (the nearest lane centre), target_lane, target_speed,
    active, crashed.
    """
    e, v = speed.shape
    _, p, n = actions.shape
    first = 1 if include_current else 0
    rows = p + first
    out_position = np.empty((e, rows, v, 2))
    out_heading, out_speed, out_accel = np.empty((e, rows, v)), np.empty((e, rows, v)), np.empty((e, rows, v))
    out_lane, out_target_lane = np.empty((e, rows, v), np.int64), np.empty((e, rows, v), np.int64)
    out_target_speed = np.empty((e, rows, v))
    out_active, out_crashed = np.empty((e, rows, v), np.bool_), np.empty((e, rows, v), np.bool_)
    known = np.empty((n, actions.max() + 1 if actions.size else 1), np.int64)  # row that computed (agent, action)
    for env in range(e):
        for row in range(rows):  # everything as it is; the agents' entries are overwritten below
            out_position[env, row] = position[env]
            out_heading[env, row], out_speed[env, row] = heading[env], speed[env]
            out_accel[env, row], out_lane[env, row] = acceleration[env], lane[env]
            out_target_lane[env, row], out_target_speed[env, row] = target_lane[env], target_speed[env]
            out_active[env, row], out_crashed[env, row] = active[env], crashed[env]
        group = env if actions.shape[0] > 1 else 0
        known[:] = -1
        for row in range(first, rows):
            for i in range(n):
                action = actions[group, row - first, i]
                free = math.isnan(overrides[group, row - first, i, 0])
                if free and known[i, action] >= 0:  # an agent's step depends on its own state and action only
                    same = known[i, action]
                    out_position[env, row, i] = out_position[env, same, i]
                    out_heading[env, row, i], out_speed[env, row, i] = (
                        out_heading[env, same, i],
                        out_speed[env, same, i],
                    )
                    out_accel[env, row, i], out_lane[env, row, i] = out_accel[env, same, i], out_lane[env, same, i]
                    out_target_lane[env, row, i] = out_target_lane[env, same, i]
                    out_target_speed[env, row, i] = out_target_speed[env, same, i]
                    continue
                if free:
                    known[i, action] = row
                x, y, h, vk, accel, lane_set, speed_set, lane_now = advance(
                    action, deciding[env, i], active[env, i], crashed[env, i],
                    position[env, i, 0], position[env, i, 1], heading[env, i], speed[env, i], target_lane[env, i],
                    target_speed[env, i], overrides[group, row - first, i, 0], overrides[group, row - first, i, 1],
                    lane_width, params,
                )  # fmt: skip
                out_position[env, row, i, 0], out_position[env, row, i, 1] = x, y
                out_heading[env, row, i], out_speed[env, row, i] = h, vk
                out_accel[env, row, i] = accel
                out_target_lane[env, row, i], out_target_speed[env, row, i] = lane_set, speed_set
                if lane_now >= 0:
                    out_lane[env, row, i] = lane_now
    return (
        out_position, out_heading, out_speed, out_accel, out_lane, out_target_lane, out_target_speed,
        out_active, out_crashed,
    )  # fmt: skip


@njit(cache=True)
def rollout(
    position, heading, speed, acceleration, lane, target_lane, target_speed, active, crashed, deciding,
    actions, steps, lane_width, params,
):  # fmt: skip
    """Every scene ``steps`` env steps on, each step under the same joint action ``actions``
    ``[N]`` (the shield's braking look ahead): :func:`predict` applied ``steps`` times, each
    step's scene the next one's start. Scenes as in :func:`predict`; returns its nine arrays
    ``[E, steps, V]`` (``[E, steps, V, 2]`` position), step ``t + 1`` in row ``t``."""
    e, v = speed.shape
    n = actions.shape[0]
    joint = np.empty((1, 1, n), np.int64)
    joint[0, 0] = actions
    overrides = np.full((1, 1, n, 2), np.nan)
    out_position = np.empty((e, steps, v, 2))
    out_heading, out_speed, out_accel = np.empty((e, steps, v)), np.empty((e, steps, v)), np.empty((e, steps, v))
    out_lane, out_target_lane = np.empty((e, steps, v), np.int64), np.empty((e, steps, v), np.int64)
    out_target_speed = np.empty((e, steps, v))
    out_active, out_crashed = np.empty((e, steps, v), np.bool_), np.empty((e, steps, v), np.bool_)
    for t in range(steps):
        nxt = predict(
            position, heading, speed, acceleration, lane, target_lane, target_speed, active, crashed, deciding,
            joint, overrides, False, lane_width, params,
        )  # fmt: skip
        position, heading = np.ascontiguousarray(nxt[0][:, 0]), np.ascontiguousarray(nxt[1][:, 0])
        speed, acceleration = np.ascontiguousarray(nxt[2][:, 0]), np.ascontiguousarray(nxt[3][:, 0])
        lane, target_lane = np.ascontiguousarray(nxt[4][:, 0]), np.ascontiguousarray(nxt[5][:, 0])
        target_speed = np.ascontiguousarray(nxt[6][:, 0])
        active, crashed = np.ascontiguousarray(nxt[7][:, 0]), np.ascontiguousarray(nxt[8][:, 0])
        out_position[:, t], out_heading[:, t], out_speed[:, t], out_accel[:, t] = position, heading, speed, acceleration
        out_lane[:, t], out_target_lane[:, t], out_target_speed[:, t] = lane, target_lane, target_speed
        out_active[:, t], out_crashed[:, t] = active, crashed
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
    dist = np.empty((batch, offsets.size, n_agents))
    lead_speed = np.empty((batch, offsets.size, n_agents))
    hx, hy = np.empty(v), np.empty(v)
    for b in range(batch):
        leaders_into(
            position, heading, speed, lane, target_lane, active, length, width, n_agents, brake_limit, offsets, b,
            dist[b], lead_speed[b], hx, hy,
        )  # fmt: skip
    return dist, lead_speed


@njit(cache=True)
def leaders_into(
    position, heading, speed, lane, target_lane, active, length, width, n_agents, brake_limit, offsets, b,
    dist, lead_speed, hx, hy,
):  # fmt: skip
    """:func:`leaders` of scene ``b`` into ``dist`` and ``lead_speed`` ``[3, N]`` (``hx``, ``hy``
    ``[V]``: scratch)."""
    v = speed.shape[1]
    x, y = position[:, :, 0], position[:, :, 1]
    dist[:] = np.inf
    lead_speed[:] = 0.0
    for j in range(v):  # half extents of the heading-rotated boxes
        cos, sin = abs(math.cos(heading[b, j])), abs(math.sin(heading[b, j]))
        hx[j] = length[j] / 2 * cos + width[j] / 2 * sin
        hy[j] = length[j] / 2 * sin + width[j] / 2 * cos
    for i in range(n_agents):
        rear_edge = x[b, i] - hx[i]
        ego_low, ego_high = min(lane[b, i], target_lane[b, i]), max(lane[b, i], target_lane[b, i])
        ego_speed_2 = speed[b, i] ** 2
        for k in range(offsets.size):
            best, best_box, pick, unknown = np.inf, np.inf, -1, False
            for j in range(v):
                if j == i or not active[b, j] or x[b, j] + hx[j] - rear_edge <= 0:
                    continue
                if offsets[k] != 0 and j >= n_agents:  # a broken-down vehicle never moves over
                    continue
                low, high = min(lane[b, j], target_lane[b, j]), max(lane[b, j], target_lane[b, j])
                if low > ego_high + offsets[k] or high < ego_low + offsets[k]:
                    continue
                dx = max(abs(x[b, j] - x[b, i]) - hx[j] - hx[i], 0.0)
                dy = max(abs(y[b, j] - y[b, i]) - hy[j] - hy[i], 0.0)
                box = math.hypot(dx, dy)
                margin = box - max(ego_speed_2 - speed[b, j] ** 2, 0.0) / (2 * brake_limit)
                if math.isnan(margin):
                    unknown = True
                elif margin < best:
                    best, best_box, pick = margin, box, j
            if unknown:
                dist[k, i], lead_speed[k, i] = np.nan, np.nan
            elif pick >= 0:
                dist[k, i], lead_speed[k, i] = best_box, speed[b, pick]


# ---------------------------------------------------------------------- the whole scene (engine)


@njit(cache=True)
def blocked_gap(x, lane, target_lane, length, is_agent, n_agents):
    """The room of each agent to the nearest broken-down vehicle ahead in its target lane (see
    ``scene.blocked_gap``). ``x``, ``lane``, ``target_lane``: ``[B, V]``; ``length``,
    ``is_agent``: ``[V]``. Returns ``[B, N]`` [m] (+inf: none; NaN where a candidate's gap is
    NaN, as numpy's ``min`` gives)."""
    out = np.empty((x.shape[0], n_agents))
    for b in range(x.shape[0]):
        blocked_gap_into(x[b], lane[b], target_lane[b], length, is_agent, out[b])
    return out


@njit(cache=True)
def blocked_gap_into(x, lane, target_lane, length, is_agent, out):
    """:func:`blocked_gap` of one scene (``x``, ``lane``, ``target_lane`` ``[V]``) into ``out`` ``[N]``."""
    for i in range(out.size):
        front, best = x[i] + length[i] / 2, np.inf
        for o in range(x.size):
            if is_agent[o] or target_lane[i] != lane[o] or not x[o] > x[i]:
                continue
            gap = x[o] - length[o] / 2 - front
            if math.isnan(gap):
                best = np.nan
                break
            best = min(best, max(gap, 0.0))
        out[i] = best


@njit(cache=True)
def braking_lookahead(
    position, heading, speed, acceleration, lane, target_lane, target_speed, active, crashed, deciding,
    actions, max_steps, lane_width, params, length, width, is_agent, brake_limit, offsets, settled_offset,
    settled_heading,
):  # fmt: skip
    """The shield's look ahead: each scene rolled on under the joint action ``actions`` ``[N]``
    (:func:`predict` step after step) until no agent's vehicle is still changing lanes (that step
    included) or ``max_steps``; after every step the signals its barriers read.

    Scenes as in :func:`predict` (``[M, V]``). Returns the signals ``[M, T, 2 + 2 * O, N]``
    (``T = max_steps``; per step: the agents' speeds, then per lane offset of ``offsets`` ``[O]``
    the binding leader's box distance and speed (:func:`leaders`), then the room to a
    broken-down car (:func:`blocked_gap`)), step ``t + 1`` in row ``t``,
    and the steps taken per scene ``[M]`` (rows past them are not written). Each distinct
    (agent, start) is stepped once for all the rows that share it (:func:`_distinct_starts`):
    the values are those of stepping every row on its own. "Changing lanes" is
    :func:`changing_lanes`."""
    m_rows, v = speed.shape
    n, n_offsets = actions.shape[0], offsets.size
    signals = np.empty((m_rows, max_steps, 2 + 2 * n_offsets, n))
    steps = np.zeros(m_rows, np.int64)
    # Each agent's path depends on its own start and the action only (see predict), and most rows
    # share most agents' starts (the shield's candidate rows: everyone else brakes), so each
    # distinct (agent, start) is stepped once, as far as a row needs it, and rows read it.
    source, origin = _distinct_starts(
        position, heading, speed, lane, target_lane, target_speed, active, crashed, deciding, n
    )
    paths = np.empty((origin.shape[0], max_steps, 6))  # x, y, heading, speed, target speed, changing
    path_lanes = np.empty((origin.shape[0], max_steps, 2), np.int64)  # lane, target lane
    ready = np.zeros(origin.shape[0], np.int64)  # steps computed per path
    # one scene's state at a step ([1, V]: the layout leaders_into reads)
    p, h, s = np.empty((1, v, 2)), np.empty((1, v)), np.empty((1, v))
    ln, tl, act = np.empty((1, v), np.int64), np.empty((1, v), np.int64), np.empty((1, v), np.bool_)
    dist, lead_speed = np.empty((n_offsets, n)), np.empty((n_offsets, n))
    hx, hy = np.empty(v), np.empty(v)
    for m in range(m_rows):
        p[0], h[0], s[0], ln[0], tl[0], act[0] = position[m], heading[m], speed[m], lane[m], target_lane[m], active[m]
        for t in range(max_steps):
            changing = False
            for i in range(n):
                u = source[m, i]
                while ready[u] <= t:  # this path's next step
                    _extend(u, origin, ready, paths, path_lanes, actions, position, heading, speed, lane, target_lane,
                            target_speed, active, crashed, deciding, lane_width, params, settled_offset,
                            settled_heading)  # fmt: skip
                p[0, i, 0], p[0, i, 1], h[0, i], s[0, i] = (
                    paths[u, t, 0],
                    paths[u, t, 1],
                    paths[u, t, 2],
                    paths[u, t, 3],
                )
                ln[0, i], tl[0, i] = path_lanes[u, t, 0], path_lanes[u, t, 1]
                changing |= paths[u, t, 5] > 0.0
            leaders_into(p, h, s, ln, tl, act, length, width, n, brake_limit, offsets, 0, dist, lead_speed, hx, hy)
            signals[m, t, 0] = s[0, :n]
            for k in range(n_offsets):
                signals[m, t, 1 + 2 * k] = dist[k]
                signals[m, t, 2 + 2 * k] = lead_speed[k]
            blocked_gap_into(p[0, :, 0], ln[0], tl[0], length, is_agent, signals[m, t, 1 + 2 * n_offsets])
            steps[m] = t + 1
            if not changing:
                break
    return signals, steps


@njit(cache=True)
def changing_lanes(active, speed, y, heading, target_lane, lane_width, settled_offset, settled_heading):
    """Whether a vehicle is still changing lanes: on the road, moving, and off its target lane's
    centre line by more than ``settled_offset`` [m] or turned by more than ``settled_heading``
    [rad] (``TrafficJamModel.maneuvering_agents``)."""
    off_line = abs(y - target_lane * lane_width) > settled_offset
    return active and speed > 0.0 and (off_line or abs(heading) > settled_heading)


@njit(cache=True)
def changing_lanes_all(active, speed, y, heading, target_lane, lane_width, settled_offset, settled_heading):
    """:func:`changing_lanes` of every vehicle of ``[B, N]`` arrays -> ``bool [B, N]``."""
    out = np.empty(speed.shape, np.bool_)
    for b in range(speed.shape[0]):
        for i in range(speed.shape[1]):
            out[b, i] = changing_lanes(
                active[b, i], speed[b, i], y[b, i], heading[b, i], target_lane[b, i], lane_width, settled_offset,
                settled_heading,
            )  # fmt: skip
    return out


@njit(cache=True)
def _distinct_starts(position, heading, speed, lane, target_lane, target_speed, active, crashed, deciding, n):
    """For :func:`braking_lookahead`: ``source`` ``[M, N]``, each (row, agent)'s path among the
    distinct (agent, start state) pairs, and ``origin`` ``[U, 2]``, each path's (row, agent) of
    first occurrence. Starts are equal when every field is (exactly; NaN never is); candidates
    are found through the agent's x sorted, so a call costs O(M log M) per agent."""
    m_rows = speed.shape[0]
    source = np.empty((m_rows, n), np.int64)
    origin = np.empty((m_rows * n, 2), np.int64)
    count = 0
    for i in range(n):
        order = np.argsort(position[:, i, 0], kind="mergesort")
        run_start, run_x = count, np.nan
        for m in order:
            x = position[m, i, 0]
            if x != run_x:  # a new value of x (or NaN): no earlier path can match
                run_start, run_x = count, x
            found = -1
            for u in range(run_start, count):
                r = origin[u, 0]
                if (
                    position[r, i, 1] == position[m, i, 1] and heading[r, i] == heading[m, i]
                    and speed[r, i] == speed[m, i] and lane[r, i] == lane[m, i]
                    and target_lane[r, i] == target_lane[m, i] and target_speed[r, i] == target_speed[m, i]
                    and active[r, i] == active[m, i] and crashed[r, i] == crashed[m, i]
                    and deciding[r, i] == deciding[m, i]
                ):  # fmt: skip
                    found = u
                    break
            if found < 0:
                origin[count, 0], origin[count, 1] = m, i
                found = count
                count += 1
            source[m, i] = found
    return source, origin[:count]


@njit(cache=True)
def _extend(
    u, origin, ready, paths, path_lanes, actions, position, heading, speed, lane, target_lane, target_speed, active,
    crashed, deciding, lane_width, params, settled_offset, settled_heading,
):  # fmt: skip
    """One more step of path ``u`` of :func:`braking_lookahead` (:func:`advance` from its last
    step, or from its row's start), and whether its vehicle is still changing lanes then."""
    m, i = origin[u, 0], origin[u, 1]
    t = ready[u]
    if t == 0:
        x, y, h, s = position[m, i, 0], position[m, i, 1], heading[m, i], speed[m, i]
        lane_now, lane_set, speed_set = lane[m, i], target_lane[m, i], target_speed[m, i]
    else:
        x, y, h, s, speed_set = (
            paths[u, t - 1, 0],
            paths[u, t - 1, 1],
            paths[u, t - 1, 2],
            paths[u, t - 1, 3],
            paths[u, t - 1, 4],
        )
        lane_now, lane_set = path_lanes[u, t - 1, 0], path_lanes[u, t - 1, 1]
    x, y, h, s, _, lane_set, speed_set, closest = advance(
        actions[i], deciding[m, i], active[m, i], crashed[m, i], x, y, h, s, lane_set, speed_set, np.nan, np.nan,
        lane_width, params,
    )  # fmt: skip
    if closest >= 0:
        lane_now = closest
    changing = changing_lanes(active[m, i], s, y, h, lane_set, lane_width, settled_offset, settled_heading)
    paths[u, t, 0], paths[u, t, 1], paths[u, t, 2], paths[u, t, 3], paths[u, t, 4] = x, y, h, s, speed_set
    paths[u, t, 5] = 1.0 if changing else 0.0
    path_lanes[u, t, 0], path_lanes[u, t, 1] = lane_now, lane_set
    ready[u] = t + 1


@njit(cache=True)
def _polygon(x, y, heading, length, width, out):
    """``RoadObject.polygon``: the rectangle's corners, closed (5 x 2), into ``out``."""
    c, s = math.cos(heading), math.sin(heading)
    half_l, half_w = length / 2, width / 2
    corners = ((-half_l, -half_w), (-half_l, half_w), (half_l, half_w), (half_l, -half_w))
    for k in range(4):
        px, py = corners[k]
        out[k, 0] = c * px + -s * py + x
        out[k, 1] = s * px + c * py + y
    out[4, 0], out[4, 1] = out[0, 0], out[0, 1]


@njit(cache=True)
def _interval_distance(min_a, max_a, min_b, max_b):
    """``utils.interval_distance``: negative when the intervals overlap."""
    return min_b - max_a if min_a < min_b else min_a - max_b


@njit(cache=True)
def _projection(polygon, nx, ny):
    """``utils.project_polygon``: (min, max) of the corners projected on the axis."""
    low = high = polygon[0, 0] * nx + polygon[0, 1] * ny
    for k in range(1, polygon.shape[0]):
        projected = polygon[k, 0] * nx + polygon[k, 1] * ny
        low, high = min(low, projected), max(high, projected)
    return low, high


@njit(cache=True)
def collide(a, b, displacement_a, displacement_b):
    """``utils.are_polygons_intersecting`` for two closed polygons ``[5, 2]`` moving by their
    displacements: (intersecting, will intersect, translation x, translation y)."""
    intersecting = will_intersect = True
    min_distance, axis_x, axis_y = np.inf, 0.0, 0.0
    dvx, dvy = displacement_a[0] - displacement_b[0], displacement_a[1] - displacement_b[1]
    for polygon in (a, b):
        for k in range(4):
            nx, ny = -polygon[k + 1, 1] + polygon[k, 1], polygon[k + 1, 0] - polygon[k, 0]
            norm = math.sqrt(nx * nx + ny * ny)
            nx, ny = nx / norm, ny / norm
            min_a, max_a = _projection(a, nx, ny)
            min_b, max_b = _projection(b, nx, ny)
            if _interval_distance(min_a, max_a, min_b, max_b) > 0:
                intersecting = False
            velocity_projection = nx * dvx + ny * dvy
            if velocity_projection < 0:
                min_a += velocity_projection
            else:
                max_a += velocity_projection
            distance = _interval_distance(min_a, max_a, min_b, max_b)
            if distance > 0:
                will_intersect = False
            if not intersecting and not will_intersect:
                return False, False, 0.0, 0.0
            if abs(distance) < min_distance:
                min_distance = abs(distance)
                dx = (a[0, 0] + a[1, 0] + a[2, 0] + a[3, 0]) / 4 - (b[0, 0] + b[1, 0] + b[2, 0] + b[3, 0]) / 4
                dy = (a[0, 1] + a[1, 1] + a[2, 1] + a[3, 1]) / 4 - (b[0, 1] + b[1, 1] + b[2, 1] + b[3, 1]) / 4
                sign = 1.0 if dx * nx + dy * ny > 0 else -1.0
                axis_x, axis_y = sign * nx, sign * ny
    if not will_intersect:
        return intersecting, False, 0.0, 0.0
    return intersecting, True, min_distance * axis_x, min_distance * axis_y


@njit(cache=True)
def _handle_collision(i, j, j_is_obstacle, position, heading, speed, length, width, crashed, impact, has_impact, dt):
    """``RoadObject.handle_collisions(i, j)`` (``i`` an agent on the road)."""
    diagonal_i = math.sqrt(length[i] ** 2 + width[i] ** 2)
    diagonal_j = math.sqrt(length[j] ** 2 + width[j] ** 2)
    dx, dy = position[j, 0] - position[i, 0], position[j, 1] - position[i, 1]
    if math.sqrt(dx * dx + dy * dy) > (diagonal_i + diagonal_j) / 2 + speed[i] * dt:
        return
    a, b = np.empty((5, 2)), np.empty((5, 2))
    _polygon(position[i, 0], position[i, 1], heading[i], length[i], width[i], a)
    _polygon(position[j, 0], position[j, 1], heading[j], length[j], width[j], b)
    displacement_a = np.array([speed[i] * math.cos(heading[i]) * dt, speed[i] * math.sin(heading[i]) * dt])
    displacement_b = np.array([speed[j] * math.cos(heading[j]) * dt, speed[j] * math.sin(heading[j]) * dt])
    intersecting, will_intersect, tx, ty = collide(a, b, displacement_a, displacement_b)
    if will_intersect:
        if j_is_obstacle:
            impact[i, 0], impact[i, 1] = tx, ty
            has_impact[i] = True
        else:
            impact[i, 0], impact[i, 1] = tx / 2, ty / 2
            impact[j, 0], impact[j, 1] = -tx / 2, -ty / 2
            has_impact[i] = has_impact[j] = True
    if intersecting:
        crashed[i] = crashed[j] = True


@njit(cache=True)
def simulate(
    position, heading, speed, acceleration, steering, lane, target_lane, target_speed, crashed, on_road,
    impact, has_impact, length, width, n_agents, actions, overrides, deciding, lane_width, params,
):  # fmt: skip
    """One env step of the scene, in place.

    ``actions`` ``[N]`` are applied by the ``deciding`` agents (``[N]`` bool: not done, not
    crashed); ``overrides`` ``[N, 2]`` (acceleration, steering; NaN: none) replace a deciding
    agent's controllers for the whole step. Agents not ``on_road`` (arrived) neither move nor
    collide; broken-down vehicles stand but can be hit (``crashed``). ``acceleration`` and
    ``steering`` hold each vehicle's last applied controls (after ``clip_actions``), ``impact``
    ``[V, 2]`` with ``has_impact`` a collision's push still to apply at the next frame.
    """
    v = speed.size
    for i in range(n_agents):
        if deciding[i]:
            target_speed[i], target_lane[i] = target(
                actions[i], True, target_lane[i], speed[i], target_speed[i], position[i, 0], position[i, 1],
                lane_width, params,
            )  # fmt: skip
    for _ in range(params.frames):
        for i in range(n_agents):  # Road.act
            if not on_road[i]:
                continue
            if deciding[i] and not math.isnan(overrides[i, 0]):
                acceleration[i], steering[i] = overrides[i, 0], overrides[i, 1]
            else:
                acceleration[i], steering[i] = control(
                    position[i, 1], heading[i], speed[i], target_speed[i], target_lane[i] * lane_width,
                    params.brake_limit, params.accel_limit,
                )  # fmt: skip
        for i in range(n_agents):  # Road.step: Vehicle.step
            if not on_road[i]:
                continue
            x, y, h, vk, acceleration[i], steering[i] = frame(
                position[i, 0], position[i, 1], heading[i], speed[i], acceleration[i], steering[i], crashed[i],
                target_speed[i] <= 0.0, params,
            )  # fmt: skip
            if has_impact[i]:
                x, y = x + impact[i, 0], y + impact[i, 1]
                crashed[i], has_impact[i] = True, False
            position[i, 0], position[i, 1], heading[i], speed[i] = x, y, h, vk
            lane[i] = closest_lane(x, y, h, lane_width, params)
        for i in range(n_agents):  # Road.step: collisions, in road order
            if not on_road[i]:
                continue
            for j in range(i + 1, v):
                if j < n_agents and not on_road[j]:
                    continue
                _handle_collision(
                    i, j, j >= n_agents, position, heading, speed, length, width, crashed, impact, has_impact,
                    params.dt,
                )  # fmt: skip
