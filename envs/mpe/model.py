"""The shield's model of the MPE particle world: mpe2's damped double integrator, and the
coasting capsules its safety barrier is made of.

Dynamics (mpe2's ``World.integrate_state``, per agent and step, ``dt`` 0.1, damping ``d`` 0.25,
mass ``m`` 1)::

    p' = p + v dt
    v' = (1 - d) v + (u + f_contact) / m dt        u = sensitivity (5) x the action's unit vector

The position one step ahead does not depend on the action; the action moves only the velocity.
So a pure distance barrier ``|p_i - p_j| >= D_safe`` cannot be kept one step at a time. The
barrier here is the *coast gap*: an agent that stops pushing (action 0, "stay") slides along
the segment from ``p`` to ``p + v dt / d`` (the sum of ``(1 - d)^k v dt``) and never leaves it.
Call that segment its *capsule* ``C_i``. ``coast_gap_i = min_j dist(C_i, C_j)`` is the closest
that ``i`` and ``j`` would come if neither pushed again. It is never more than their distance,
since each capsule starts at its agent. So ``coast_gap >= D_safe`` keeps the spec's meaning and
is stronger: agents are never closer than ``D_safe``, at the steps and between them.

Agents choose at once, so the shield splits each pair's gap (buffered Voronoi cells, Zhou et al.
2017). At the current state, the closest points of ``C_i`` and ``C_j`` define a line between them,
normal ``n_ij``, at the midpoint offset ``m_ij``. Agent ``i`` answers for its own side: its
*next* capsule must keep ``m_ij - max_{x in C_i'} n_ij . x`` of room to that line, and ``j`` the
same on its side. In a predicted scene, ``coast_gap_i`` is twice the least such room, measured
to the lines of the scene the step started from (:attr:`Snapshot.normals`, :attr:`Snapshot.offsets`).
In a scene's own lines it equals the true gap. When every agent's executed action keeps
``2 room >= D_safe``, the true gaps afterwards are at least ``D_safe``, whatever the others did.
Staying is always certified: the next capsule lies inside the current one. Contact forces depend
only on the current positions, so the prediction includes them exactly. Action 0 is
``reference_action``; no action is *interacting*, because ``i``'s barrier in its own rows does not
depend on what the others do.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import kernels

#: the discrete actions' unit force directions, in mpe2's Discrete(5) order
ACTION_DIRECTIONS = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
STAY = 0


@dataclass(frozen=True)
class Snapshot:
    """The agents' state for the shield. Arrays may carry leading batch axes ``...``.

    ``position``, ``velocity``: ``[..., N, 2]`` (world units, units per second). ``normals``
    ``[..., N, N, 2]`` and ``offsets`` ``[..., N, N]``: the dividing lines of the scene the step
    started from (row ``i``, column ``j``: ``n_ij`` points from ``i`` toward ``j``; the diagonal is
    unused). A snapshot the env takes carries its own lines (:func:`dividing_lines`)."""

    position: np.ndarray
    velocity: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray


def dividing_lines(
    position: np.ndarray, velocity: np.ndarray, coast: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The capsules' pairwise distances ``[N, N]`` (+inf on the diagonal), the lines between them:
    ``normals`` ``[N, N, 2]`` (unit, from ``i``'s closest point toward ``j``'s) and ``offsets``
    ``[N, N]`` (``n_ij`` . the midpoint of the closest points). Where capsules touch or cross, the
    normal is the direction between the agents: the state is unsafe then, and the shield only
    asks that it get no worse (:func:`.kernels.dividing_lines`)."""
    return kernels.dividing_lines(
        np.ascontiguousarray(position, dtype=np.float64), np.ascontiguousarray(velocity, dtype=np.float64), float(coast)
    )


def coast_gap(snap: Snapshot, coast: float) -> np.ndarray:
    """``[..., N]``: twice each agent's least room between its capsule and the snapshot's dividing
    lines (the coast gap to the nearest other agent in the scene's own lines); +inf alone."""
    start, end = snap.position, snap.position + coast * snap.velocity  # the capsules' ends
    normals, offsets = snap.normals, snap.offsets
    # n_ij . x for x = agent i's capsule ends: [..., N, N]
    reach = np.maximum(
        np.sum(normals * start[..., :, None, :], axis=-1), np.sum(normals * end[..., :, None, :], axis=-1)
    )
    room = offsets - reach
    n = room.shape[-1]
    room = np.where(np.eye(n, dtype=bool), np.inf, room)
    return 2.0 * room.min(axis=-1)


def nearest_agent_distance(position: np.ndarray) -> np.ndarray:
    """``[..., N]``: each agent's centre distance to the nearest other agent (+inf alone)."""
    gaps = np.linalg.norm(position[..., :, None, :] - position[..., None, :, :], axis=-1)
    n = gaps.shape[-1]
    return np.where(np.eye(n, dtype=bool), np.inf, gaps).min(axis=-1)


def contact_forces(position: np.ndarray, sizes: np.ndarray, contact_force: float, contact_margin: float) -> np.ndarray:
    """``[..., N, 2]``: mpe2's soft contact forces between colliding agents
    (``World.get_collision_force``, summed over partners). Landmarks do not collide."""
    delta = position[..., :, None, :] - position[..., None, :, :]  # p_i - p_j
    dist = np.linalg.norm(delta, axis=-1)
    n = dist.shape[-1]
    off = ~np.eye(n, dtype=bool)
    dist_min = sizes[:, None] + sizes[None, :]
    k = contact_margin
    with np.errstate(invalid="ignore", divide="ignore"):
        penetration = np.logaddexp(0, -(dist - dist_min) / k) * k
        force = contact_force * delta / dist[..., None] * penetration[..., None]
    return np.where(off[..., None], force, 0.0).sum(axis=-2)


class MPEModel:
    """Scenario model for :class:`stlmarl.shield.Shield` (see :class:`stlmarl.shield.ScenarioModel`).

    Controls ``u`` are the force [mass units x world units / s^2] on an agent, per axis; action
    ``a`` applies ``sensitivity * ACTION_DIRECTIONS[a]``.
    """

    n_actions = len(ACTION_DIRECTIONS)
    reference_action = STAY
    worst_action = STAY  # the others' action in an agent's rows: its own barrier does not depend on it
    control_names = ("force_x", "force_y")

    def __init__(
        self,
        n_agents: int,
        *,
        sizes: np.ndarray,
        dt: float = 0.1,
        damping: float = 0.25,
        mass: float = 1.0,
        sensitivity: float = 5.0,
        contact_force: float = 1e2,
        contact_margin: float = 1e-3,
    ):
        self.n_agents = int(n_agents)
        self.sizes = np.asarray(sizes, dtype=np.float64)
        self.dt, self.damping, self.mass, self.sensitivity = float(dt), float(damping), float(mass), float(sensitivity)
        self.contact_force, self.contact_margin = float(contact_force), float(contact_margin)
        #: [s] how far ahead a coasting agent's capsule reaches, in units of its velocity
        self.coast = self.dt / self.damping
        self.forces = self.sensitivity * ACTION_DIRECTIONS
        self.control_low = np.full(2, -self.sensitivity)
        self.control_high = np.full(2, self.sensitivity)
        self.interacting_actions = np.zeros(self.n_actions, dtype=bool)

    def snapshot(self, position: np.ndarray, velocity: np.ndarray) -> Snapshot:
        """A scene with its own dividing lines."""
        return self.scene(position, velocity)[1]

    def scene(self, position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, Snapshot]:
        """The capsules' pairwise distances ``[N, N]`` (+inf on the diagonal) and the scene with
        its own dividing lines, from one pass of :func:`dividing_lines`."""
        position = np.asarray(position, dtype=np.float64)
        velocity = np.asarray(velocity, dtype=np.float64)
        gaps, normals, offsets = dividing_lines(position, velocity, self.coast)
        return gaps, Snapshot(position, velocity, normals, offsets)

    def signals(self, snap: Snapshot, names=None) -> dict[str, np.ndarray]:
        """The safety signals ``coast_gap`` and ``dist_nearest_agent``, ``[..., N]``."""
        out = {"coast_gap": coast_gap(snap, self.coast), "dist_nearest_agent": nearest_agent_distance(snap.position)}
        return out if names is None else {name: out[name] for name in names if name in out}

    def active_agents(self, snap: Snapshot) -> np.ndarray:
        """``[..., N]`` bool: every agent acts until the episode ends."""
        return np.ones(snap.position.shape[:-1], dtype=bool)

    def candidate_actions(self, snap: Snapshot) -> np.ndarray:
        """[N, A, N]: agent i tries each action, every other agent stays."""
        n, a = self.n_agents, self.n_actions
        joint = np.full((n, a, n), STAY, dtype=np.int64)
        joint[np.arange(n), :, np.arange(n)] = np.arange(a)
        return joint

    def nominal_controls(self, snap: Snapshot, actions: np.ndarray) -> np.ndarray:
        """[P, N, 2]: the forces the actions apply."""
        return self.forces[np.asarray(actions, dtype=np.int64)]

    def predict(
        self, snap: Snapshot, actions: np.ndarray, controls: np.ndarray | None = None, include_current: bool = False
    ) -> Snapshot:
        """The scenes one env step later for joint actions ``[P, N]``: ``[..., P, N, 2]``
        (``[..., 1 + P, N, 2]`` with the current scene first), mpe2's update with its contact
        forces; ``controls`` ``[P, N, 2]`` (NaN: none) replace the actions' forces. The dividing
        lines stay those of ``snap``."""
        force = self.nominal_controls(snap, actions)  # [P, N, 2]
        if controls is not None:
            controls = np.asarray(controls, dtype=np.float64)
            force = np.where(np.isnan(controls), force, controls)
        p, v = snap.position[..., None, :, :], snap.velocity[..., None, :, :]  # [..., 1, N, 2]
        contact = contact_forces(snap.position, self.sizes, self.contact_force, self.contact_margin)[..., None, :, :]
        position = np.broadcast_to(p + v * self.dt, (*p.shape[:-3], len(force), *p.shape[-2:]))
        velocity = v * (1 - self.damping) + (force + contact) / self.mass * self.dt
        normals, offsets = snap.normals[..., None, :, :, :], snap.offsets[..., None, :, :]
        if include_current:
            position = np.concatenate([p, position], axis=-3)
            velocity = np.concatenate([v, velocity], axis=-3)
        return Snapshot(position, velocity, normals, offsets)

    def stack(self, snaps: list[Snapshot]) -> Snapshot:
        """Several envs' snapshots as one with a leading env axis (:meth:`Shield.mask_batch`)."""
        return Snapshot(*(np.stack([getattr(s, f.name) for s in snaps]) for f in dataclasses.fields(Snapshot)))
