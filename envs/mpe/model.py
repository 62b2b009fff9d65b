"""The shield's model of the MPE particle world: mpe2's damped double integrator, and the
backups its safety barrier is made of (the spec's ``shield.backup``: ``brake``, the default, or
``coast``).

Dynamics (mpe2's ``World.integrate_state``, per agent and step, ``dt`` 0.1, damping ``d`` 0.25,
mass ``m`` 1)::

    p' = p + v dt
    v' = (1 - d) v + (u + f_contact) / m dt        u = sensitivity (5) x the action's unit vector

The position one step ahead does not depend on the action; the action moves only the velocity.
So a pure distance barrier ``|p_i - p_j| >= D_safe`` cannot be kept one step at a time. The
barrier is kept along a *backup*, a policy each agent can always fall back on, and the set
``B_i`` it sweeps from the agent's state: every position the agent would pass through, from now
on, if it followed the backup (contact forces aside, below).

* ``coast``: stop pushing (action 0, "stay"). The agent slides along the segment from ``p`` to
  ``p + v dt / d`` (the sum of ``(1 - d)^k v dt``), its *capsule*. Signal ``coast_gap``.
* ``brake``: each step the push, of staying and the four axis pushes, that leaves the least speed
  (:func:`.kernels.braking_path`), until staying is best, then coast. ``B_i`` is the convex hull
  of the positions along the way *from the next step on* (the next position ``p + v dt`` does not
  depend on the action, and the step that led here kept the current one safe) and the coasting
  segment's end. At terminal speed 2 it spans 0.2 to 0.4 ahead where the capsule spans 0 to 0.8,
  so the same guarantee forbids less; a push brakes one axis at a time, so the path may drift
  sideways (up to about 0.1), and a pair's braking gap is the smaller one in about a fifth of
  random scenes (``tests/envs/test_mpe_shield.py``). Signal ``brake_gap``.

Both backups are deterministic functions of the agent's velocity, so the set swept from the
state after one backup step is a part of the set swept from the state before (the tail of the
same path): ``B(next) ⊆ B(now)``.

Agents choose at once, so the shield splits each pair's gap (buffered Voronoi cells, Zhou et al.
2017). At the current state, the closest points of ``B_i`` and ``B_j`` (convex sets) define a line
between them, normal ``n_ij``, through their midpoint, offset ``m_ij``; each set lies on its own
side, ``gap_ij / 2`` from the line. Agent ``i`` answers for its own side: its *next* set ``B_i'``
must keep ``m_ij - max_{x in B_i'} n_ij . x`` of room to that line, and ``j`` the same on its
side. The signal (``coast_gap`` or ``brake_gap``) is twice the least such room, measured to the
lines of the scene the step started from (:attr:`Snapshot.normals`, :attr:`Snapshot.offsets`);
in a scene's own lines it is the true least distance between ``B_i`` and the others' sets. It is
never more than the agents' distance (the capsules hold the agents; the braking hulls their
next positions). The proof, with the barrier ``gap >= D_safe``, the spec's CBF rate 1
(``h(x') >= 0``), and a state where every gap is ``>= D_safe`` and every pair ``D_safe`` apart (as
at a reset: agents at rest, spawned ``D_safe`` apart; and, by 1, after every step):

1. *Safe from the next step on, whatever the others do.* Agent ``i``'s room depends on its own
   next state only: on its action and on the contact forces, which depend on the current
   positions only and are predicted exactly. If every agent's executed action keeps
   ``2 room >= D_safe``, then ``B_i'`` and ``B_j'`` lie on opposite sides of line ``ij``, each
   ``D_safe / 2`` or more from it, so they are ``D_safe`` apart, and with them the agents at every
   later step both spend on their backups. The next positions are in ``B_i`` and ``B_j``
   (coasting: ``B_i'`` holds them too), ``gap_ij >= D_safe`` apart: so after the step every pair is
   ``D_safe`` apart and every gap ``>= D_safe``, the state this proof starts from.
2. *The backup is always certified.* In the next scene's own lines each room is half the gap,
   ``>= D_safe / 2`` by 1; the backup's action leads to ``B_i'' ⊆ B_i'``, whose room is no less. So
   from such a state every agent has a certified action: no fallback.

What each agent assumes of the others: nothing about their actions this step (its own room
does not depend on them), only that they too take certified actions. Contact forces act between
agents closer than their sizes plus a soft margin (mpe2's ``contact_margin`` 1e-3); the backups'
paths leave them out. At ``D_safe`` (the sum of two radii) that force is at most
``contact_force x margin x log 2`` = 0.07, a velocity change of 0.007 in one step, and it decays
by ``e`` every further 1e-3: with every pair ``D_safe`` apart the backups' paths are exact to about
1e-4 of a world unit. The tests check the invariant and the absence of fallbacks on many seeds.
Action 0 is ``reference_action``; no action is *interacting*, because ``i``'s barrier in its own
rows does not depend on what the others do.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from . import kernels

#: the discrete actions' unit force directions, in mpe2's Discrete(5) order
ACTION_DIRECTIONS = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
STAY = 0
#: each backup (the spec's ``shield.backup``) and the name of its gap signal
GAP_SIGNALS = {"brake": "brake_gap", "coast": "coast_gap"}
DEFAULT_BACKUP = "brake"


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


def brake_gap(snap: Snapshot, model: MPEModel) -> np.ndarray:
    """``[..., N]``: twice each agent's least room between its braking path's hull and the
    snapshot's dividing lines (:func:`coast_gap` for the braking backup); +inf alone."""
    position, velocity = np.asarray(snap.position, dtype=np.float64), np.asarray(snap.velocity, dtype=np.float64)
    shape = np.broadcast_shapes(position.shape, velocity.shape, (*snap.normals.shape[:-2], 2))
    n = shape[-2]
    flat = (-1, n, 2)
    normals = np.broadcast_to(snap.normals, (*shape[:-2], n, n, 2)).reshape(-1, n, n, 2)
    offsets = np.broadcast_to(snap.offsets, (*shape[:-2], n, n)).reshape(-1, n, n)
    room = kernels.braking_room(
        np.ascontiguousarray(np.broadcast_to(position, shape).reshape(flat)),
        np.ascontiguousarray(np.broadcast_to(velocity, shape).reshape(flat)),
        np.ascontiguousarray(normals),
        np.ascontiguousarray(offsets),
        *model.braking,
    )
    return 2.0 * room.reshape(shape[:-1])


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
    ``a`` applies ``sensitivity * ACTION_DIRECTIONS[a]``. ``backup``: ``brake`` or ``coast`` (the
    module doc); its barrier signal is :attr:`gap_signal`.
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
        backup: str = DEFAULT_BACKUP,
    ):
        if backup not in GAP_SIGNALS:
            raise ValueError(f"shield.backup must be one of {sorted(GAP_SIGNALS)}, got {backup!r}")
        self.backup = backup
        #: the name of the backup's barrier signal: ``brake_gap`` or ``coast_gap``
        self.gap_signal = GAP_SIGNALS[backup]
        self.n_agents = int(n_agents)
        self.sizes = np.asarray(sizes, dtype=np.float64)
        self.dt, self.damping, self.mass, self.sensitivity = float(dt), float(damping), float(mass), float(sensitivity)
        self.contact_force, self.contact_margin = float(contact_force), float(contact_margin)
        #: [s] how far ahead a coasting agent's capsule reaches, in units of its velocity
        self.coast = self.dt / self.damping
        #: the braking path's constants (:func:`.kernels.braking_path`: dt, keep, push, mass)
        self.braking = (self.dt, 1.0 - self.damping, self.sensitivity, self.mass)
        self.forces = self.sensitivity * ACTION_DIRECTIONS
        self.control_low = np.full(2, -self.sensitivity)
        self.control_high = np.full(2, self.sensitivity)
        self.interacting_actions = np.zeros(self.n_actions, dtype=bool)

    def snapshot(self, position: np.ndarray, velocity: np.ndarray) -> Snapshot:
        """A scene with its own dividing lines."""
        return self.scene(position, velocity)[1]

    def scene(self, position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, Snapshot]:
        """The backup sets' pairwise distances ``[..., N, N]`` (+inf on the diagonal) and the
        scene with its own dividing lines, for positions and velocities ``[..., N, 2]`` (one env,
        or a batch along leading axes), in one compiled call (:func:`.kernels.batch_lines`:
        :func:`dividing_lines` for coast, :func:`.kernels.braking_lines` for brake, per env)."""
        position = np.ascontiguousarray(position, dtype=np.float64)
        velocity = np.ascontiguousarray(velocity, dtype=np.float64)
        lead, n = position.shape[:-2], position.shape[-2]
        gaps, normals, offsets = kernels.batch_lines(
            position.reshape(-1, n, 2), velocity.reshape(-1, n, 2), self.backup == "brake", self.coast, *self.braking
        )
        return gaps.reshape(*lead, n, n), Snapshot(
            position, velocity, normals.reshape(*lead, n, n, 2), offsets.reshape(*lead, n, n)
        )

    def gap(self, snap: Snapshot) -> np.ndarray:
        """The backup's gap signal ``[..., N]`` (:func:`coast_gap` or :func:`brake_gap`)."""
        return coast_gap(snap, self.coast) if self.backup == "coast" else brake_gap(snap, self)

    def signals(self, snap: Snapshot, names=None) -> dict[str, np.ndarray]:
        """The safety signals, ``[..., N]``: the backup's gap (:attr:`gap_signal`) and
        ``dist_nearest_agent``."""
        out = {self.gap_signal: self.gap(snap), "dist_nearest_agent": nearest_agent_distance(snap.position)}
        return out if names is None else {name: out[name] for name in names if name in out}

    def active_agents(self, snap: Snapshot) -> np.ndarray:
        """``[..., N]`` bool: every agent acts until the episode ends."""
        return np.ones(snap.position.shape[:-1], dtype=bool)

    def backup_actions(self, snap: Snapshot) -> np.ndarray:
        """``[..., N]``: each agent's backup action now: ``STAY`` (coast), or the push that leaves
        the least speed, ties to the lower action (brake; :func:`.kernels.braking_path`'s rule)."""
        velocity = np.asarray(snap.velocity, dtype=np.float64)
        if self.backup == "coast":
            return np.full(velocity.shape[:-1], STAY, dtype=np.int64)
        after = velocity[..., None, :] * (1.0 - self.damping) + self.forces / self.mass * self.dt  # [..., N, A, 2]
        return np.argmin(np.sum(after**2, axis=-1), axis=-1)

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


def spec_with_backup(spec_file: str | Path, backup: str, directory: str | Path) -> Path:
    """A copy of an MPE spec file in ``directory`` whose shield falls back on ``backup``: its
    ``shield.backup`` set and its formulas reading that backup's gap signal instead of the
    other's (for benchmarks and tests that compare the backups on one spec)."""
    if backup not in GAP_SIGNALS:
        raise ValueError(f"backup must be one of {sorted(GAP_SIGNALS)}, got {backup!r}")
    data = yaml.safe_load(Path(spec_file).read_text())
    data["shield"] = {**(data.get("shield") or {}), "backup": backup}
    signal = GAP_SIGNALS[backup]
    for other in set(GAP_SIGNALS.values()) - {signal}:
        pattern = re.compile(rf"\b{other}\b")
        for formula in data["formulas"]:
            formula["formula"] = pattern.sub(signal, formula["formula"])
        if other in data.get("signals", {}):
            data["signals"][signal] = f"the {backup} backup's gap (envs.mpe.model)"
    path = Path(directory) / f"{Path(spec_file).stem}_{backup}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
