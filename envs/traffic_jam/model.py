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

import dataclasses

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from . import scene
from .core import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT, STOP_HOLD_SPEED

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
        self.interacting_actions = np.zeros(self.n_actions, dtype=bool)
        self.interacting_actions[[LANE_LEFT, LANE_RIGHT]] = True
        self.reference_action = KEEP

    def signals(self, snap: scene.Snapshot, names=None) -> dict[str, np.ndarray]:
        return scene.stl_signals(snap, names)

    def candidate_actions(self, snap: scene.Snapshot) -> np.ndarray:
        """[N, A, N]: agent i tries each action, every other agent brakes (its worst for i)."""
        n, a = self.n_agents, self.n_actions
        joint = np.full((n, a, n), self.worst_action, dtype=np.int64)
        joint[np.arange(n), :, np.arange(n)] = np.arange(a)
        return joint

    def active_agents(self, snap: scene.Snapshot) -> np.ndarray:
        """[N] bool: agents still deciding (on the road, not crashed)."""
        n = self.n_agents
        return snap.active[..., :n] & ~snap.crashed[..., :n]

    def _controls(self, y, heading, speed, target_speed, lane_y):
        """One frame of highway-env's controllers: (acceleration, steering), elementwise.

        The same arithmetic as ``ControlledVehicle.steering_control`` on a straight lane
        (heading 0) and ``AgentVehicle.speed_control``, with ``np.clip`` spelled as
        minimum/maximum (its Python overhead dominates on these small arrays).
        """
        speed_nz = np.maximum(speed, 1e-2) if (speed >= 0).all() else _not_zero(speed)
        lateral_speed = -_KP_LATERAL * (y - lane_y)
        heading_command = np.arcsin(np.minimum(np.maximum(lateral_speed / speed_nz, -1.0), 1.0))
        heading_ref = np.minimum(np.maximum(heading_command, -np.pi / 4), np.pi / 4)
        heading_rate = _KP_HEADING * (((heading_ref - heading) + np.pi) % (2 * np.pi) - np.pi)
        slip = np.arcsin(np.minimum(np.maximum(Vehicle.LENGTH / 2 / speed_nz * heading_rate, -1.0), 1.0))
        steering = np.minimum(np.maximum(np.arctan(2 * np.tan(slip)), -_MAX_STEERING), _MAX_STEERING)
        accel = np.minimum(np.maximum(_KP_A * (target_speed - speed), -self.brake_limit), self.accel_limit)
        full_stop = np.where(speed > 0.0, -self.brake_limit, 0.0)  # AgentVehicle: target 0 = full braking
        return np.where(target_speed <= 0.0, full_stop, accel), steering

    def _targets(self, snap: scene.Snapshot, actions: np.ndarray):
        """AgentVehicle.apply, vectorized: the targets after ``actions`` ([P, N]) -> [..., P, V]
        each (``...``: the snapshot's env-batch dims, see :meth:`stack`)."""
        p, n = actions.shape
        lead = snap.speed.shape[:-1]
        v = snap.speed.shape[-1]
        deciding = np.zeros((*lead, p, v), dtype=bool)
        deciding[..., :n] = self.active_agents(snap)[..., None, :]
        a = np.zeros((p, v), dtype=np.int64)
        a[:, :n] = actions
        target_lane, speed, target_speed = (
            snap.target_lane[..., None, :],
            snap.speed[..., None, :],
            snap.target_speed[..., None, :],
        )
        step_lane = np.where(a == LANE_LEFT, -1, np.where(a == LANE_RIGHT, 1, 0))
        lane = np.where(deciding, np.clip(target_lane + step_lane, 0, self.lanes_count - 1), target_lane)
        throttle = np.where(a > BRAKE, a - BRAKE - 1, 0)
        faster = np.clip(speed + self.throttle_levels[throttle], 0.0, self.max_speed)
        new_speed = np.where(a == BRAKE, 0.0, np.where(a > BRAKE, faster, target_speed))
        return deciding, np.where(deciding, new_speed, target_speed), lane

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
        )
        return np.stack([accel, steering], axis=-1)

    def predict(
        self,
        snap: scene.Snapshot,
        actions: np.ndarray,
        controls: np.ndarray | None = None,
        include_current: bool = False,
    ) -> scene.Snapshot:
        """The scene one env step later for each joint action ``actions[p]`` ([P, N] ints).

        ``controls`` ([P, N, 2], NaN = none) replaces the controllers' output by a constant
        (acceleration, steering) for the whole step, as a CBF-QP correction does. Returns a
        snapshot whose moving state is batched ``[P, V]`` (``[1 + P, V]`` with the current scene
        as row 0 when ``include_current``). Only agents on the road move; obstacles stand.
        """
        actions = np.asarray(actions)
        p, n = actions.shape
        lead = snap.speed.shape[:-1]  # env-batch dims of a stacked snapshot, or ()
        deciding, target_speed, target_lane = self._targets(snap, actions)
        deciding, target_speed, target_lane = deciding[..., :n], target_speed[..., :n], target_lane[..., :n]
        moving = snap.active[..., None, :n]
        x = np.broadcast_to(snap.position[..., None, :n, 0], (*lead, p, n))
        y = np.broadcast_to(snap.position[..., None, :n, 1], (*lead, p, n))
        heading = np.broadcast_to(snap.heading[..., None, :n], (*lead, p, n))
        speed = np.broadcast_to(snap.speed[..., None, :n], (*lead, p, n))
        crashed = snap.crashed[..., None, :n]
        overridden = None
        if controls is not None:
            overridden = deciding & ~np.isnan(controls[..., 0])
        lane_y = target_lane * snap.lane_width
        half_length = Vehicle.LENGTH / 2
        hold = moving & (target_speed <= 0)
        any_hold, all_moving, any_crashed = bool(hold.any()), bool(moving.all()), bool(crashed.any())
        for _ in range(self.frames):
            accel, steering = self._controls(y, heading, speed, target_speed, lane_y)
            if overridden is not None:
                steering = np.where(overridden, controls[..., 1], steering)
                accel = np.where(overridden, controls[..., 0], accel)
            if any_crashed:  # Vehicle.clip_actions: a crashed vehicle brakes to a stop, straight
                steering = np.where(crashed, 0.0, steering)
                accel = np.where(crashed, -speed, accel)
            if (speed > Vehicle.MAX_SPEED).any():
                accel = np.where(speed > Vehicle.MAX_SPEED, np.minimum(accel, Vehicle.MAX_SPEED - speed), accel)
            # Vehicle.step: the kinematic bicycle model
            beta = np.arctan(0.5 * np.tan(steering))
            step = speed * self.dt if all_moving else np.where(moving, speed * self.dt, 0.0)
            direction = heading + beta
            x = x + step * np.cos(direction)
            y = y + step * np.sin(direction)
            heading = heading + step * np.sin(beta) / half_length
            speed = speed + accel * self.dt if all_moving else np.where(moving, speed + accel * self.dt, speed)
            if any_hold:  # AgentVehicle.step: the stop hold
                speed = np.where(hold & (speed < STOP_HOLD_SPEED), 0.0, speed)

        lanes_y = np.arange(self.lanes_count) * snap.lane_width
        lane = np.where(moving, np.argmin(np.abs(y[..., None] - lanes_y), axis=-1), snap.lane[..., None, :n])
        rows = p + include_current
        axis = len(lead)
        agent_rows = (slice(None),) * axis + (slice(int(include_current), None), slice(None, n))

        def same(current: np.ndarray) -> np.ndarray:
            """[..., rows, V]: ``current`` in every row."""
            return np.repeat(np.expand_dims(current, axis), rows, axis=axis)

        def full(agent_part: np.ndarray, current: np.ndarray) -> np.ndarray:
            """[..., rows, V]: the agents' predicted values, the other vehicles' as they are."""
            out = same(current)
            out[agent_rows] = agent_part
            return out

        return snap.replace(
            position=full(np.stack([x, y], axis=-1), snap.position),
            speed=full(speed, snap.speed),
            heading=full(heading, snap.heading),
            acceleration=full(np.where(moving, accel, 0.0), snap.acceleration),
            lane=full(lane, snap.lane),
            active=same(snap.active),
            crashed=same(snap.crashed),
            target_speed=full(target_speed, snap.target_speed),
            target_lane=full(target_lane, snap.target_lane),
            wait=snap.wait if not lead else np.expand_dims(snap.wait, axis),
        )

    #: the Snapshot fields that differ between the envs of one batch (stacked by :meth:`stack`)
    STACKED = (
        "position",
        "speed",
        "heading",
        "acceleration",
        "lane",
        "active",
        "crashed",
        "target_speed",
        "target_lane",
        "wait",
    )

    def stack(self, snaps: list[scene.Snapshot]) -> scene.Snapshot:
        """The snapshots of several envs of one configuration as one, with a leading env axis on
        the fields of :data:`STACKED` (``[E, V]``...): :meth:`predict` then predicts every env
        at once (``[E, rows, V]``). Raises ValueError if the envs' fixed scenes differ."""
        first = snaps[0]
        fixed = [f.name for f in dataclasses.fields(first) if f.name not in self.STACKED and f.name != "step"]
        shapes, values = _fixed_part(first, fixed)
        for other in snaps[1:]:  # one comparison per snapshot; field by field only to name a mismatch
            other_shapes, other_values = _fixed_part(other, fixed)
            if other_shapes != shapes or not np.array_equal(other_values, values):
                for name in fixed:
                    a, b = getattr(first, name), getattr(other, name)
                    if np.shape(a) != np.shape(b) or not np.array_equal(a, b):
                        raise ValueError(f"cannot stack snapshots whose {name!r} differ")
        return first.replace(**{name: np.stack([getattr(s, name) for s in snaps]) for name in self.STACKED})


def _fixed_part(snap: scene.Snapshot, names: list[str]) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """The shapes of the fields ``names`` and all their values in one flat array."""
    parts = [getattr(snap, name) for name in names]
    return [np.shape(p) for p in parts], np.concatenate([np.ravel(p) for p in parts])
