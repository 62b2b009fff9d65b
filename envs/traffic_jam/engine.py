"""The compiled backend of Traffic-jam: highway-env's simulation of the whole scene, as numba
loops over numpy arrays.

One env step is what ``AbstractEnv._simulate`` does with our vehicles: the agents' new targets
(``AgentVehicle.apply``), then per simulation frame ``Road.act`` (each agent's controllers, or a
control override), ``Road.step`` (``Vehicle.step``: ``clip_actions``, the kinematic bicycle, a
pending collision impact, the closest lane; ``AgentVehicle``'s stop hold) and the collision
pass (every pair of vehicles on the road in road order, then each vehicle against every
broken-down vehicle, with ``RoadObject.handle_collisions``: a sphere pre-check, then the
separating-axis test of ``utils.are_polygons_intersecting`` with the frame's displacements;
"will intersect" sets an impact applied at the vehicle's next frame, "intersecting" crashes
both). The per-vehicle arithmetic is :mod:`.kernels`' (shared with the shield's model) and keeps
highway-env's order of operations; ``tests/envs/test_traffic_jam_backends.py`` runs both
backends side by side and demands the same scenes, crashes and arrivals.

Arrays: vehicles are agents first (``n_agents``), then the broken-down vehicles; positions
``[V, 2]`` [m], headings [rad], speeds [m/s]. :class:`CompiledScene` holds one scene's moving
state and writes it into highway-env's vehicle objects for rendering (:meth:`CompiledScene.sync`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import kernels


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
            target_speed[i], target_lane[i] = kernels.target(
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
                acceleration[i], steering[i] = kernels.control(
                    position[i, 1], heading[i], speed[i], target_speed[i], target_lane[i] * lane_width,
                    params.brake_limit, params.accel_limit,
                )  # fmt: skip
        for i in range(n_agents):  # Road.step: Vehicle.step
            if not on_road[i]:
                continue
            x, y, h, vk, acceleration[i], steering[i] = kernels.frame(
                position[i, 0], position[i, 1], heading[i], speed[i], acceleration[i], steering[i], crashed[i],
                target_speed[i] <= 0.0, params,
            )  # fmt: skip
            if has_impact[i]:
                x, y = x + impact[i, 0], y + impact[i, 1]
                crashed[i], has_impact[i] = True, False
            position[i, 0], position[i, 1], heading[i], speed[i] = x, y, h, vk
            lane[i] = kernels.closest_lane(x, y, h, lane_width, params)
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


class CompiledScene:
    """One Traffic-jam scene's moving state as arrays, stepped by :func:`simulate`.

    Built from highway-env's freshly placed vehicles (so both backends start from the same
    draw of the env's generator); after that the arrays are the truth and the vehicle objects
    are only written for drawing (:meth:`sync`).
    """

    def __init__(self, agents: list, obstacles: list, config: dict, lane_width: float):
        everything = [*agents, *obstacles]
        self.n_agents = len(agents)
        self.params = kernels.params(config)
        self.lane_width = float(lane_width)
        self.position = np.array([o.position for o in everything], dtype=np.float64)
        self.heading = np.array([o.heading for o in everything], dtype=np.float64)
        self.speed = np.array([o.speed for o in everything], dtype=np.float64)
        self.acceleration = np.zeros(len(everything))
        self.steering = np.zeros(len(everything))
        self.lane = np.array([o.lane_index[2] for o in everything], dtype=np.int64)
        self.target_lane = np.array(
            [v.target_lane_index[2] for v in agents] + [o.lane_index[2] for o in obstacles], dtype=np.int64
        )
        self.target_speed = np.array([v.target_speed for v in agents] + [0.0] * len(obstacles))
        self.crashed = np.zeros(len(everything), dtype=bool)
        self.on_road = np.ones(len(everything), dtype=bool)
        self.impact = np.zeros((len(everything), 2))
        self.has_impact = np.zeros(len(everything), dtype=bool)
        self.length = np.array([o.LENGTH for o in everything], dtype=np.float64)
        self.width = np.array([o.WIDTH for o in everything], dtype=np.float64)
        self._no_overrides = np.full((self.n_agents, 2), np.nan)

    def step(self, actions, overrides: dict[int, tuple[float, float]], deciding: np.ndarray) -> None:
        """One env step: ``actions`` ``[N]`` ints, ``overrides`` agent index -> (acceleration,
        steering) for this step, ``deciding`` ``[N]`` bool (the agents whose action counts)."""
        controls = self._no_overrides
        if overrides:
            controls = controls.copy()
            for i, control in overrides.items():
                controls[i] = control
        simulate(
            self.position, self.heading, self.speed, self.acceleration, self.steering, self.lane,
            self.target_lane, self.target_speed, self.crashed, self.on_road, self.impact, self.has_impact,
            self.length, self.width, self.n_agents, np.asarray(actions, dtype=np.int64), controls,
            np.ascontiguousarray(deciding, dtype=np.bool_), self.lane_width, self.params,
        )  # fmt: skip

    def load(self, i: int, vehicle) -> None:
        """Take agent ``i``'s kinematic state and targets from its vehicle object (a placed scene)."""
        self.position[i] = vehicle.position
        self.heading[i], self.speed[i] = vehicle.heading, vehicle.speed
        self.lane[i], self.target_lane[i] = vehicle.lane_index[2], vehicle.target_lane_index[2]
        self.target_speed[i] = vehicle.target_speed

    def sync(self, agents: list, obstacles: list, road) -> None:
        """Write the state into highway-env's objects (positions, headings, speeds, controls,
        lanes, crashes; arrived agents off ``road.vehicles``), so that its viewer draws it."""
        for k, obj in enumerate([*agents, *obstacles]):
            obj.position = self.position[k].copy()
            obj.heading, obj.speed = float(self.heading[k]), float(self.speed[k])
            obj.crashed = bool(self.crashed[k])
            if k < self.n_agents:
                obj.lane_index = (*obj.lane_index[:2], int(self.lane[k]))
                obj.lane = road.network.get_lane(obj.lane_index)
                obj.target_lane_index = (*obj.target_lane_index[:2], int(self.target_lane[k]))
                obj.target_speed = float(self.target_speed[k])
                obj.action = {"acceleration": float(self.acceleration[k]), "steering": float(self.steering[k])}
        road.vehicles = [v for v, on in zip(agents, self.on_road, strict=False) if on]
