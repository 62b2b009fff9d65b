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
both). The loops are :func:`.kernels.simulate`, beside the shield's model whose per-vehicle
arithmetic they share, in highway-env's order of operations;
``tests/envs/test_traffic_jam_backends.py`` runs both backends side by side and demands the same
scenes, crashes and arrivals.

Arrays: vehicles are agents first (``n_agents``), then the broken-down vehicles; positions
``[V, 2]`` [m], headings [rad], speeds [m/s]. :class:`CompiledScene` holds one scene's moving
state and writes it into highway-env's vehicle objects for rendering (:meth:`CompiledScene.sync`).
"""

from __future__ import annotations

import numpy as np

from . import kernels


class CompiledScene:
    """One Traffic-jam scene's moving state as arrays, stepped by :func:`.kernels.simulate`.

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
        self.is_agent = np.arange(len(everything)) < self.n_agents
        self._no_overrides = np.full((self.n_agents, 2), np.nan)

    def step(self, actions, overrides: dict[int, tuple[float, float]], deciding: np.ndarray) -> None:
        """One env step: ``actions`` ``[N]`` ints, ``overrides`` agent index -> (acceleration,
        steering) for this step, ``deciding`` ``[N]`` bool (the agents whose action counts)."""
        controls = self._no_overrides
        if overrides:
            controls = controls.copy()
            for i, control in overrides.items():
                controls[i] = control
        kernels.simulate(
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
