"""The shield's model of Traffic-jam: highway-env's own controllers and kinematic bicycle step,
vectorized over a batch of candidate joint actions.

For a discrete action, :class:`AgentVehicle` sets the controllers' targets; at every simulation
frame highway-env's ``ControlledVehicle`` then computes steering (lateral position -> heading ->
steering cascade) and acceleration (speed P-controller, bounded here), and ``Vehicle.step``
integrates the bicycle model. :meth:`TrafficJamModel.predict` does exactly that with numpy for
many scenes at once (``tests/envs/test_traffic_jam_model.py`` checks it against the simulator);
collisions are not modelled: the shield's job is that there are none.
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from . import scene
from .core import BRAKE, LANE_LEFT, LANE_RIGHT, STOP_HOLD_SPEED

_KP_A, _KP_HEADING, _KP_LATERAL = ControlledVehicle.KP_A, ControlledVehicle.KP_HEADING, ControlledVehicle.KP_LATERAL
_MAX_STEERING = ControlledVehicle.MAX_STEERING_ANGLE


def _not_zero(x: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    """highway_env.utils.not_zero, elementwise."""
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


class TrafficJamModel:
    """Scenario model for :class:`stlmarl.shield.Shield` (see :class:`stlmarl.shield.ScenarioModel`).

    Controls ``u`` are (acceleration [m/s^2], steering angle [rad]); the worst admissible action
    of another agent, for an agent's front barriers, is to brake (its leader slowing hardest).
    """

    control_names = ("acceleration", "steering")

    def __init__(self, config: dict):
        self.n_agents = int(config["n_agents"])
        self.n_actions = 4 + len(config["throttle_levels"])
        self.throttle_levels = np.asarray(config["throttle_levels"], dtype=np.float64)
        self.lanes_count = int(config["lanes_count"])
        self.frames = int(config["simulation_frequency"] // config["policy_frequency"])
        self.dt = 1.0 / config["simulation_frequency"]
        self.accel_limit, self.brake_limit = float(config["accel_limit"]), float(config["brake_limit"])
        self.max_speed = float(config["max_speed"])
        self.control_low = np.array([-self.brake_limit, -_MAX_STEERING])
        self.control_high = np.array([self.accel_limit, _MAX_STEERING])
        self.worst_action = BRAKE

    def signals(self, snap: scene.Snapshot) -> dict[str, np.ndarray]:
        return scene.stl_signals(snap)

    def active_agents(self, snap: scene.Snapshot) -> np.ndarray:
        """[N] bool: agents still deciding (on the road, not crashed)."""
        n = self.n_agents
        return snap.active[:n] & ~snap.crashed[:n]

    def _controls(self, y, heading, speed, target_speed, lane_y, crashed):
        """One frame of highway-env's controllers: (acceleration, steering), elementwise."""
        # ControlledVehicle.steering_control on a straight lane (heading 0)
        speed_nz = _not_zero(speed)
        lateral_speed = -_KP_LATERAL * (y - lane_y)
        heading_ref = np.clip(np.arcsin(np.clip(lateral_speed / speed_nz, -1, 1)), -np.pi / 4, np.pi / 4)
        heading_rate = _KP_HEADING * (((heading_ref - heading) + np.pi) % (2 * np.pi) - np.pi)
        slip = np.arcsin(np.clip(Vehicle.LENGTH / 2 / speed_nz * heading_rate, -1, 1))
        steering = np.clip(np.arctan(2 * np.tan(slip)), -_MAX_STEERING, _MAX_STEERING)
        # AgentVehicle.speed_control: a bounded P-controller
        accel = np.clip(_KP_A * (target_speed - speed), -self.brake_limit, self.accel_limit)
        return accel, steering

    def _targets(self, snap: scene.Snapshot, actions: np.ndarray):
        """AgentVehicle.apply, vectorized: the targets after ``actions`` ([P, N]) -> [P, V] each."""
        p, n = actions.shape
        v = snap.speed.shape[-1]
        deciding = np.zeros((p, v), dtype=bool)
        deciding[:, :n] = self.active_agents(snap)
        a = np.zeros((p, v), dtype=np.int64)
        a[:, :n] = actions
        step_lane = np.where(a == LANE_LEFT, -1, np.where(a == LANE_RIGHT, 1, 0))
        lane = np.where(deciding, np.clip(snap.target_lane + step_lane, 0, self.lanes_count - 1), snap.target_lane)
        throttle = np.where(a > BRAKE, a - BRAKE - 1, 0)
        faster = np.clip(snap.speed + self.throttle_levels[throttle], 0.0, self.max_speed)
        new_speed = np.where(a == BRAKE, 0.0, np.where(a > BRAKE, faster, snap.target_speed))
        return deciding, np.where(deciding, new_speed, snap.target_speed), lane

    def nominal_controls(self, snap: scene.Snapshot, actions: np.ndarray) -> np.ndarray:
        """[P, N, 2]: the (acceleration, steering) the controllers apply in the step's first frame."""
        _, target_speed, target_lane = self._targets(snap, np.asarray(actions))
        n = self.n_agents
        accel, steering = self._controls(
            snap.position[:n, 1],
            snap.heading[:n],
            snap.speed[:n],
            target_speed[:, :n],
            target_lane[:, :n] * snap.lane_width,
            snap.crashed[:n],
        )
        return np.stack([accel, np.broadcast_to(steering, accel.shape)], axis=-1)

    def predict(self, snap: scene.Snapshot, actions: np.ndarray, controls: np.ndarray | None = None) -> scene.Snapshot:
        """The scene one env step later for each joint action ``actions[p]`` ([P, N] ints).

        ``controls`` ([P, N, 2], NaN = none) replaces the controllers' output by a constant
        (acceleration, steering) for the whole step, as a CBF-QP correction does. Returns a
        snapshot whose moving state is batched ``[P, V]``.
        """
        actions = np.asarray(actions)
        p, n = actions.shape
        v = snap.speed.shape[-1]
        moving = (np.arange(v) < n) & snap.active  # agents on the road; obstacles stand
        deciding, target_speed, target_lane = self._targets(snap, actions)
        x = np.broadcast_to(snap.position[:, 0], (p, v)).copy()
        y = np.broadcast_to(snap.position[:, 1], (p, v)).copy()
        heading = np.broadcast_to(snap.heading, (p, v)).copy()
        speed = np.broadcast_to(snap.speed, (p, v)).copy()
        crashed = np.broadcast_to(snap.crashed, (p, v))
        override = np.full((p, v, 2), np.nan)
        if controls is not None:
            override[:, :n] = controls
        overridden = deciding & ~np.isnan(override[..., 0])
        lane_y = target_lane * snap.lane_width
        half_length = Vehicle.LENGTH / 2
        accel = np.zeros((p, v))
        for _ in range(self.frames):
            accel, steering = self._controls(y, heading, speed, target_speed, lane_y, crashed)
            steering = np.where(overridden, override[..., 1], steering)
            accel = np.where(overridden, override[..., 0], accel)
            # Vehicle.clip_actions: a crashed vehicle brakes to a stop, straight; the speed bound
            steering = np.where(crashed, 0.0, steering)
            accel = np.where(crashed, -speed, accel)
            accel = np.where(speed > Vehicle.MAX_SPEED, np.minimum(accel, Vehicle.MAX_SPEED - speed), accel)
            # Vehicle.step: the kinematic bicycle model
            beta = np.arctan(0.5 * np.tan(steering))
            x = np.where(moving, x + speed * np.cos(heading + beta) * self.dt, x)
            y = np.where(moving, y + speed * np.sin(heading + beta) * self.dt, y)
            heading = np.where(moving, heading + speed * np.sin(beta) / half_length * self.dt, heading)
            speed = np.where(moving, speed + accel * self.dt, speed)
            # AgentVehicle.step: the stop hold
            speed = np.where(moving & (target_speed <= 0) & (speed > 0) & (speed < STOP_HOLD_SPEED), 0.0, speed)

        lanes_y = np.arange(self.lanes_count) * snap.lane_width
        lane = np.where(moving, np.argmin(np.abs(y[..., None] - lanes_y), axis=-1), snap.lane)
        return snap.replace(
            position=np.stack([x, y], axis=-1),
            speed=speed,
            heading=heading,
            acceleration=np.where(moving, accel, 0.0),
            lane=lane,
            active=np.broadcast_to(snap.active, (p, v)),
            crashed=crashed,
            target_speed=target_speed,
            target_lane=target_lane,
        )
