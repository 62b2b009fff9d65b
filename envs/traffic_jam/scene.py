"""The Traffic-jam scene as numpy arrays, and pure functions of it: STL signals, observations.

The shield evaluates the STL predicates on *predicted* scenes, so everything here is a function
of a :class:`Snapshot` alone, never of the simulator. Vehicles are indexed agents first (in agent
order), then the broken-down vehicles. Units: metres, seconds, m/s, m/s^2, radians.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from . import kernels, scene_kernels

INF = np.inf
LANE_OFFSETS = {"front": 0, "left_front": -1, "right_front": 1}  # lane 0 is the leftmost
LANE_OFFSET_ARRAY = np.array(list(LANE_OFFSETS.values()), dtype=np.int64)
_LEADER_SIGNALS = {f"{kind}_{lane}" for kind in ("dist", "speed") for lane in LANE_OFFSETS}
#: the signals :func:`stl_signals` provides (those of envs/specs/traffic_jam.yaml)
SIGNALS = ("speed", *sorted(_LEADER_SIGNALS), "dist_blocked", "dist_dest", "dist_road", "wait")

#: observation scales: positions / 100 m, speeds / 20 m/s, accelerations / 5 m/s^2
POSITION_SCALE, SPEED_SCALE, ACCEL_SCALE = 100.0, 20.0, 5.0
OBS_BOUND = 10.0  # observations are clipped to [-10, 10]
_SCALES = np.array([POSITION_SCALE, SPEED_SCALE, ACCEL_SCALE])
OWN_FEATURES = 9  # x, y, vx, vy, ax, ay, cos h, sin h, wait / duration
OTHER_FEATURES = 9  # present, dx, dy, dvx, dvy, ax, ay, cos h, sin h
OBSTACLE_FEATURES = 3  # present, dx, dy
DEST_FEATURES = 2  # dx, dy to the destination


@dataclass(frozen=True)
class Snapshot:
    """One instant of the scene. Arrays have one row per vehicle (``V`` = agents + obstacles)
    unless marked ``[N]`` (agents only).

    The shield predicts a batch of scenes at once: then the moving state (position, speed,
    heading, acceleration, lane, active, crashed, targets) carries leading batch dims
    ``[..., V]``, the rest stays as it is. :func:`stl_signals` works on both.
    """

    position: np.ndarray  # [V, 2] centre (x, y) [m]
    speed: np.ndarray  # [V] [m/s]
    heading: np.ndarray  # [V] [rad]
    acceleration: np.ndarray  # [V] longitudinal acceleration last applied [m/s^2]
    lane: np.ndarray  # [V] int lane index (0 = leftmost)
    length: np.ndarray  # [V] [m]
    width: np.ndarray  # [V] [m]
    is_agent: np.ndarray  # [V] bool
    active: np.ndarray  # [V] bool: on the road (arrived agents have left it)
    crashed: np.ndarray  # [V] bool
    target_speed: np.ndarray  # [V] the speed controller's set-point [m/s] (0 for obstacles)
    target_lane: np.ndarray  # [V] int the lane the lateral controller steers to
    destination: np.ndarray  # [N, 2] p_i,dest [m]
    wait: np.ndarray  # [N] int: steps waited in front of the narrow road (t_wait)
    p_road: np.ndarray  # [2] the narrow-road point [m]
    lanes_count: int
    lane_width: float
    step: int = 0
    duration: int = 150
    brake_limit: float = 5.0  # [m/s^2]: ranks the leaders (see leaders)

    @property
    def n_agents(self) -> int:
        return int(self.destination.shape[0])

    def replace(self, **changes) -> Snapshot:
        """A copy with ``changes`` (fields not re-validated; ``dataclasses.replace`` costs
        several microseconds per call, and env steps and the shield call this often)."""
        unknown = set(changes) - _FIELDS
        if unknown:
            raise TypeError(f"Snapshot has no field(s) {sorted(unknown)}")
        out = copy.copy(self)
        out.__dict__.update(changes)
        return out


_FIELDS = frozenset(f.name for f in dataclasses.fields(Snapshot))


def leaders(snap: Snapshot) -> tuple[np.ndarray, np.ndarray]:
    """For every agent and each lane of :data:`LANE_OFFSETS` (own, left, right), the leading
    vehicle in that lane: among the active vehicles ahead of or beside the agent (not entirely
    behind: front edge beyond the agent's rear edge), the one that binds the safe-distance rule,
    i.e. with the least ``d - max(v_ego**2 - v**2, 0) / (2 brake_limit)`` where ``d`` is the distance
    between the two vehicles' bounding boxes (each vehicle's heading-rotated rectangle lies inside its
    axis-aligned box, so box distances never overstate the real gap). Returned: that distance
    (+inf if none or no such lane) and its speed (0 if none). Usually that is the nearest one; a
    stopped car behind a moving one binds first, so the barrier does not jump when the moving
    one leaves the lane. Both ``[..., 3, N]``; batched snapshots (leading dims on the moving state) give
    batched results.

    "In a lane" counts lane changes as they are commanded, not only once they are done: a vehicle
    spans the lanes from its current one to its target lane, and vehicle ``j`` is in agent
    ``i``'s lane ``+ offset`` when their spans (``i``'s shifted by the offset) overlap. So a car
    that starts to move into a lane is a leader there at once, while still far away sideways,
    and the barrier shrinks continuously as it comes over, instead of jumping when its centre
    crosses the lane line.

    The broken-down vehicles (never agents) count in an agent's own lane span only, not in the
    neighbouring lanes: the neighbouring-lane conjuncts of phi_i1 guard against a vehicle that
    may move over in front of the ego, and a broken-down one never does. Counted there, a car
    passing the blockage in the open lane would crawl beside it (2 m lateral box gap: at most
    sqrt(2 a_brake (2 - eps_1)) = 3.2 m/s). Once the ego commands a change toward one, it is in
    the ego's own span and binds its front conjunct at once.

    A candidate whose distance is NaN (a scene that cannot be judged) makes both results NaN.
    The loops are compiled (:func:`.kernels.leaders`).
    """
    lead = snap.speed.shape[:-1]
    flat = functools.partial(_flat, snap.speed.shape)
    dist, speed = kernels.leaders(
        flat(snap.position, last=(2,)),
        flat(snap.heading),
        flat(snap.speed),
        flat(snap.lane, np.int64),
        flat(snap.target_lane, np.int64),
        flat(snap.active, np.bool_),
        np.ascontiguousarray(snap.length, dtype=np.float64),
        np.ascontiguousarray(snap.width, dtype=np.float64),
        snap.n_agents,
        float(snap.brake_limit),
        LANE_OFFSET_ARRAY,
    )
    out_shape = (*lead, len(LANE_OFFSETS), snap.n_agents)
    return dist.reshape(out_shape), speed.reshape(out_shape)


def stl_signals(snap: Snapshot, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Every signal of ``envs/specs/traffic_jam.yaml`` (or only ``names``), one value per agent:
    ``[..., N]``."""
    n = snap.n_agents
    wanted = set(SIGNALS if names is None else names)
    signals = {"speed": np.array(snap.speed[..., :n], dtype=np.float64)}
    if wanted & _LEADER_SIGNALS:
        dist, speed = leaders(snap)
        for k, name in enumerate(LANE_OFFSETS):
            signals[f"dist_{name}"], signals[f"speed_{name}"] = dist[..., k, :], speed[..., k, :]
    if "dist_blocked" in wanted:
        signals["dist_blocked"] = blocked_gap(snap)
    pos = snap.position[..., :n, :]
    if "dist_dest" in wanted:
        signals["dist_dest"] = _distance(pos, snap.destination)
    if "dist_road" in wanted:
        signals["dist_road"] = _distance(pos, snap.p_road)
    if "wait" in wanted:
        wait = snap.wait.astype(np.float64)
        shape = signals["speed"].shape
        signals["wait"] = wait if wait.shape == shape else np.broadcast_to(wait, shape)
    return signals


def blocked_gap(snap: Snapshot) -> np.ndarray:
    """``[..., N]`` [m]: the gap along the road from each agent's front to the rear of the nearest
    broken-down vehicle ahead of it in its *target* lane (+inf if none): the room it keeps to turn
    out. A car that has committed to leaving the lane (its target is another lane) has none
    there; its current lane's car still binds the front conjunct of phi_i1 while it turns out."""
    flat = functools.partial(_flat, snap.speed.shape)
    gap = kernels.blocked_gap(
        flat(snap.position[..., 0]),
        flat(snap.lane, np.int64),
        flat(snap.target_lane, np.int64),
        np.ascontiguousarray(snap.length, dtype=np.float64),
        np.ascontiguousarray(snap.is_agent, dtype=np.bool_),
        snap.n_agents,
    )  # compiled: as numpy it was the largest share of a compiled env step
    return gap.reshape(*snap.speed.shape[:-1], snap.n_agents)


def _flat(shape: tuple[int, ...], values: np.ndarray, dtype=np.float64, last: tuple[int, ...] = ()) -> np.ndarray:
    """``values`` as ``[B, V, *last]`` for the kernels: contiguous, the batch dims of ``shape``
    (``[..., V]``, the moving state's) flattened, broadcast only where they differ."""
    if values.shape != (*shape, *last):
        values = np.broadcast_to(values, (*shape, *last))
    return np.ascontiguousarray(values, dtype=dtype).reshape(-1, shape[-1], *last)


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance over the last axis (x, y): ``sqrt(dx*dx + dy*dy)``, as numpy's norm."""
    d = np.subtract(a, b)
    return scene_kernels.row_norms(d.reshape(-1, 2)).reshape(d.shape[:-1])


def observation_size(n_agents: int, obstacles_observed: int) -> int:
    return OWN_FEATURES + (n_agents - 1) * OTHER_FEATURES + obstacles_observed * OBSTACLE_FEATURES + DEST_FEATURES


def observations(snap: Snapshot, obstacles_observed: int) -> np.ndarray:
    """[N, obs] float32, one row per agent (the paper's list).

    Row layout: own kinematics (x, y relative to p_road, vx, vy, ax, ay, cos h, sin h) and
    wait / duration; for every other agent in agent order (skipping itself): present, its
    kinematics relative to the ego (dx, dy, dvx, dvy), its ax, ay, cos h, sin h; the
    ``obstacles_observed`` nearest broken-down vehicles: present, dx, dy; the destination dx, dy.
    Positions / 100 m, speeds / 20 m/s, accelerations / 5 m/s^2; absent entries are zeros, and
    so is the whole row of an agent no longer on the road; everything clipped to +-10.
    The loops are compiled (:func:`.scene_kernels.observations`).
    """
    return scene_kernels.observations(
        *_moving(snap),
        snap.is_agent,
        snap.wait,
        snap.destination,
        snap.p_road,
        float(snap.duration),
        int(obstacles_observed),
        _SCALES,
        OBS_BOUND,
    )


def state_size(n_agents: int, n_obstacles: int) -> int:
    return n_agents * (8 + 1 + 1 + 1 + DEST_FEATURES) + n_obstacles * 2 + 1


def global_state(snap: Snapshot) -> np.ndarray:
    """[state] float32 for a centralized critic: per agent its kinematics (as in
    :func:`observations`), active, crashed, wait / duration and destination offset; the
    obstacles' positions relative to p_road; the elapsed fraction of the episode."""
    return scene_kernels.global_state(
        *_moving(snap),
        snap.crashed,
        snap.is_agent,
        snap.wait,
        snap.destination,
        snap.p_road,
        float(snap.step),
        float(snap.duration),
        _SCALES,
        OBS_BOUND,
    )


def _moving(snap: Snapshot) -> tuple[np.ndarray, ...]:
    """(position, heading, speed, acceleration, active) of one scene, as the kernels take them."""
    return (
        np.ascontiguousarray(snap.position, dtype=np.float64),
        np.ascontiguousarray(snap.heading, dtype=np.float64),
        np.ascontiguousarray(snap.speed, dtype=np.float64),
        np.ascontiguousarray(snap.acceleration, dtype=np.float64),
        np.ascontiguousarray(snap.active, dtype=np.bool_),
    )
