"""The shield's model of Traffic-jam: highway-env's own controllers and kinematic bicycle step,
over a batch of candidate joint actions.

For a discrete action, :class:`AgentVehicle` sets the controllers' targets; at every simulation
frame highway-env's ``ControlledVehicle`` then computes steering (lateral position -> heading ->
steering cascade) and acceleration (speed P-controller, bounded here), and ``Vehicle.step``
integrates the bicycle model. :meth:`TrafficJamModel.predict` does exactly that for many scenes
and candidate actions at once, in compiled loops (:mod:`.kernels`);
``tests/envs/test_traffic_jam_model.py`` checks it against the simulator. Collisions are not
modelled: the shield's job is that there are none.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import kernels, scene
from .config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT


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
        self.control_low = np.array([-self.brake_limit, -kernels.MAX_STEERING])
        self.control_high = np.array([self.accel_limit, kernels.MAX_STEERING])
        self.worst_action = BRAKE
        self.interacting_actions = np.zeros(self.n_actions, dtype=bool)
        self.interacting_actions[[LANE_LEFT, LANE_RIGHT]] = True
        self.reference_action = KEEP
        self.params = kernels.params(config)
        self._last_stacked: list[list] | None = None  # the fixed fields of the last stack's snapshots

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

    def nominal_controls(self, snap: scene.Snapshot, actions: np.ndarray) -> np.ndarray:
        """[P, N, 2]: the (acceleration, steering) the controllers apply in the step's first frame."""
        n = self.n_agents
        return kernels.nominal_controls(
            *(
                np.ascontiguousarray(a[:n])
                for a in (snap.position[:, 0], snap.position[:, 1], snap.heading, snap.speed)
            ),
            np.ascontiguousarray(snap.target_lane[:n], dtype=np.int64),
            np.ascontiguousarray(snap.target_speed[:n], dtype=np.float64),
            np.ascontiguousarray(self.active_agents(snap)),
            np.ascontiguousarray(actions, dtype=np.int64),
            float(snap.lane_width),
            self.params,
        )

    def predict(
        self,
        snap: scene.Snapshot,
        actions: np.ndarray,
        controls: np.ndarray | None = None,
        include_current: bool = False,
    ) -> scene.Snapshot:
        """The scene one env step later for each joint action ``actions[p]`` ([P, N] ints; or
        ``[E, P, N]`` for a stacked snapshot: scene ``e`` under its own ``actions[e]``).

        ``controls`` ([P, N, 2] or [E, P, N, 2], NaN = none) replaces the controllers' output by a constant
        (acceleration, steering) for the whole step, as a CBF-QP correction does. Returns a
        snapshot whose moving state is batched ``[..., P, V]`` (``[..., 1 + P, V]`` with the
        current scene as row 0 when ``include_current``; ``...``: the env axis of a stacked
        snapshot, see :meth:`stack`). Only agents on the road move; obstacles stand. The loops
        are compiled (:func:`.kernels.predict`).
        """
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        batched = snap.speed.ndim == 2  # a stacked snapshot [E, V]; else one scene [V]
        if controls is None:
            controls = np.full((*actions.shape, 2), np.nan)
        if actions.ndim == 2:  # the same joint actions for every scene
            actions, controls = actions[None], np.asarray(controls)[None]
        elif not batched or len(actions) != len(snap.speed):
            raise ValueError(f"per-scene actions {actions.shape} need a stacked snapshot of as many scenes")

        predicted = kernels.predict(
            *self._kernel_scenes(snap, one_scene=not batched),
            actions,
            np.ascontiguousarray(controls, dtype=np.float64),
            bool(include_current),
            float(snap.lane_width),
            self.params,
        )
        fields = dict(zip(_KERNEL_FIELDS, predicted if batched else (a[0] for a in predicted), strict=True))
        return snap.replace(**fields, wait=snap.wait[:, None] if batched else snap.wait)

    def rollout(self, snap: scene.Snapshot, action: int, steps: int) -> scene.Snapshot:
        """Each scene of a stacked snapshot ``[M, V]`` ``steps`` env steps on, every agent taking
        ``action`` at every step: the moving state ``[M, steps, V]``, step ``t + 1`` in row ``t``
        (what ``steps`` calls of :meth:`predict` and :meth:`select` give, in one compiled call)."""
        if snap.speed.ndim != 2:
            raise ValueError("rollout takes a stacked snapshot [M, V]")
        path = kernels.rollout(
            *self._kernel_scenes(snap, one_scene=False),
            np.full(self.n_agents, action, dtype=np.int64),
            int(steps),
            float(snap.lane_width),
            self.params,
        )
        return snap.replace(**dict(zip(_KERNEL_FIELDS, path, strict=True)), wait=snap.wait[:, None])

    #: the signals :meth:`lookahead` gives, in its order (the shield compiles its barriers to them)
    lookahead_signals = (
        "speed",
        *(f"{kind}_{lane}" for lane in scene.LANE_OFFSETS for kind in ("dist", "speed")),
        "dist_blocked",
    )

    def lookahead(self, snap: scene.Snapshot, action: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Each scene of a stacked snapshot ``[M, V]`` rolled on, every agent taking ``action``
        at every step, until no agent's vehicle is changing lanes (:meth:`maneuvering`; that step
        included) or ``steps``: the signals of :attr:`lookahead_signals` after every step
        ``[M, steps, S, N]`` (step ``t + 1`` in row ``t``) and the steps taken ``[M]``. One
        compiled call (:func:`.kernels.braking_lookahead`): what :meth:`rollout`,
        :meth:`signals` and :meth:`maneuvering` give, step by step, without the scenes."""
        if snap.speed.ndim != 2:
            raise ValueError("lookahead takes a stacked snapshot [M, V]")
        return kernels.braking_lookahead(
            *self._kernel_scenes(snap, one_scene=False),
            np.full(self.n_agents, action, dtype=np.int64),
            int(steps),
            float(snap.lane_width),
            self.params,
            np.ascontiguousarray(snap.length, dtype=np.float64),
            np.ascontiguousarray(snap.width, dtype=np.float64),
            np.ascontiguousarray(snap.is_agent, dtype=np.bool_),
            float(snap.brake_limit),
            scene.LANE_OFFSET_ARRAY,
            self.SETTLED_OFFSET,
            self.SETTLED_HEADING,
        )

    def _kernel_scenes(self, snap: scene.Snapshot, *, one_scene: bool) -> tuple[np.ndarray, ...]:
        """The moving state and the deciding agents as :func:`.kernels.predict` takes them:
        contiguous, with a leading scene axis (added for ``one_scene``)."""

        def scenes(values: np.ndarray, dtype=np.float64) -> np.ndarray:
            values = np.ascontiguousarray(values, dtype=dtype)
            return values[None] if one_scene else values

        return (
            scenes(snap.position),
            scenes(snap.heading),
            scenes(snap.speed),
            scenes(snap.acceleration),
            scenes(snap.lane, np.int64),
            scenes(snap.target_lane, np.int64),
            scenes(snap.target_speed),
            scenes(snap.active, np.bool_),
            scenes(snap.crashed, np.bool_),
            scenes(self.active_agents(snap), np.bool_),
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
        at once (``[E, rows, V]``). Raises ValueError if the envs' fixed scenes differ.

        The fixed fields are compared once for a set of objects: a call whose snapshots hold the
        very objects of the last call that stacked (their fixed arrays, which the envs never write
        in place; the compiled backend's stay the same objects for an episode) skips the
        comparison."""
        first = snaps[0]
        fixed = [f.name for f in dataclasses.fields(first) if f.name not in self.STACKED and f.name != "step"]
        held = [[getattr(s, name) for name in fixed] for s in snaps]
        last = self._last_stacked
        if last is not None and len(last) == len(held) and all(map(_same_objects, last, held)):
            return self._stacked(snaps)
        shapes, values = _fixed_part(first, fixed)
        for other in snaps[1:]:  # one comparison per snapshot; field by field only to name a mismatch
            other_shapes, other_values = _fixed_part(other, fixed)
            if other_shapes != shapes or not np.array_equal(other_values, values):
                for name in fixed:
                    a, b = getattr(first, name), getattr(other, name)
                    if np.shape(a) != np.shape(b) or not np.array_equal(a, b):
                        raise ValueError(f"cannot stack snapshots whose {name!r} differ")
        self._last_stacked = held  # strong references: their ids cannot be reused while held
        return self._stacked(snaps)

    def _stacked(self, snaps: list[scene.Snapshot]) -> scene.Snapshot:
        return snaps[0].replace(**{name: np.stack([getattr(s, name) for s in snaps]) for name in self.STACKED})

    #: the most env steps the shield's backup check looks ahead (everyone braking): enough for
    #: any vehicle to brake to a standstill from max_speed (4 s at 20 m/s and 5 m/s^2) or settle
    lookahead_steps = 20
    #: lateral offset [m] and heading [rad] below which a vehicle's lane change counts as done
    SETTLED_OFFSET, SETTLED_HEADING = 0.05, 0.005

    def maneuvering(self, snap: scene.Snapshot) -> np.ndarray:
        """``[...]`` bool per scene of a stacked snapshot ``[..., V]``: some moving vehicle is still
        changing lanes (off its target lane's centre line, or not yet straight). Braking keeps a
        lane change going (the lateral controller steers on), so one predicted step does not show
        how close it brings the vehicle to others; the shield then looks further ahead."""
        return self.maneuvering_agents(snap).any(axis=-1)

    def maneuvering_agents(self, snap: scene.Snapshot) -> np.ndarray:
        """``[..., N]`` bool: which agents' vehicles are moving and still changing lanes (see
        :meth:`maneuvering`). Whatever such an agent commands, its vehicle goes on sideways (up to
        45 degrees at a crawl), toward the cars of the next lane."""
        n = self.n_agents
        lead = snap.speed.shape[:-1]

        def agents(values: np.ndarray, dtype=np.float64) -> np.ndarray:
            return np.ascontiguousarray(np.broadcast_to(values[..., :n], (*lead, n)), dtype=dtype).reshape(-1, n)

        changing = kernels.changing_lanes_all(
            agents(snap.active, np.bool_),
            agents(snap.speed),
            agents(snap.position[..., 1]),
            agents(snap.heading),
            agents(snap.target_lane, np.int64),
            float(snap.lane_width),
            self.SETTLED_OFFSET,
            self.SETTLED_HEADING,
        )  # the rule the compiled look ahead applies (kernels.changing_lanes)
        return changing.reshape(*lead, n)

    def slack(self, snap: scene.Snapshot) -> np.ndarray:
        """``[...]`` per scene: an upper bound [m] on how much braking can still shrink a box
        distance beyond what the safe-distance form accounts for: the largest remaining lateral
        travel of a lane change under way, plus half a car length for its box's turn back."""
        n = self.n_agents
        offset = np.abs(snap.position[..., :n, 1] - snap.target_lane[..., :n] * snap.lane_width)
        moving = snap.active[..., :n] & (snap.speed[..., :n] > 0.0)
        return np.where(moving, offset, 0.0).max(axis=-1) + snap.length[:n].max() / 2

    def select(self, snap: scene.Snapshot, index: tuple[np.ndarray, ...]) -> scene.Snapshot:
        """The scenes ``index`` (a tuple of index arrays over the leading dims, e.g. (env, row))
        of a batched snapshot, as one stacked snapshot ``[M, V]`` that :meth:`predict` takes."""
        lead = snap.speed.ndim - 1
        fields = {name: getattr(snap, name)[index] for name in self.STACKED if name != "wait"}
        wait = np.asarray(snap.wait)
        if wait.ndim == 1:  # one scene's wait, shared by its predicted rows
            wait = np.broadcast_to(wait, (len(index[0]), wait.size))
        else:  # [E, 1, N] (or [M, 1, N]): per scene, broadcast over rows
            wait = wait[index[0], 0] if lead == 2 else wait[index[0]]
        return snap.replace(**fields, wait=np.ascontiguousarray(wait))


#: the Snapshot fields of :func:`.kernels.predict`'s and :func:`.kernels.rollout`'s outputs, in order
_KERNEL_FIELDS = (
    "position", "heading", "speed", "acceleration", "lane", "target_lane", "target_speed", "active", "crashed",
)  # fmt: skip


def _same_objects(these: list, those: list) -> bool:
    """Whether two lists hold the same objects (identity), in order."""
    return all(a is b for a, b in zip(these, those, strict=True))


def _fixed_part(snap: scene.Snapshot, names: list[str]) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """The shapes of the fields ``names`` and all their values in one flat array."""
    parts = [getattr(snap, name) for name in names]
    return [np.shape(p) for p in parts], np.concatenate([np.ravel(p) for p in parts])
