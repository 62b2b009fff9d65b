"""Exact open-loop plans for one particle alone: mpe2's Discrete(5) actions that visit a
landmark and then end the episode on another, found (or proven impossible) by a mixed-integer
linear program (scipy's HiGHS).

Dynamics (mpe2's, as in :mod:`.model`; ``dt``, damping ``d``, ``gain`` = sensitivity / mass)::

    p_{t+1} = p_t + v_t dt        v_{t+1} = (1 - d) v_t + gain u_t dt

with ``u_t`` the action's unit vector (``ACTION_DIRECTIONS``), so every position is linear in the
controls: ``p_t = p_0 + a_t v_0 + sum_j C[t, j] u_j`` (:func:`control_map`). Step ``t`` of a plan
is the action taken at env step ``t``; ``p_t`` is the position after ``t`` env steps, the one the
env checks for "visited" and "covered". The program has one binary per step and pushing action
(4 per step; none of them is "stay") and one per candidate visiting step.

A disc of radius ``eps`` is not linear; it is bracketed by regular polygons of ``sides`` sides:

- ``inner=True``: the inscribed polygon, inside the disc. A plan found reaches the disc.
- ``inner=False``: the circumscribed polygon, around the disc. No plan found: none reaches it.

So the two answers bound what any policy can make one agent do in the episode's time, with the
real action set (``bench.mpe_reachability``). Contact forces and the other agents are left out: a
plan is for an agent alone. :func:`team_bound` asks the same of a whole team at once, with every
pair kept apart: an upper bound on how many agents any policy under the shield brings through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp

from .model import ACTION_DIRECTIONS, STAY

PUSHES = ACTION_DIRECTIONS[1:]  # [4, 2]: left, right, down, up (actions 1..4)
MILP_OPTIMAL, MILP_INFEASIBLE = 0, 2  # scipy.optimize.milp's result.status
INNER_MARGIN = 1e-4  # world units: an inner plan's end clears the disc's edge by this, beyond solver tolerances


@dataclass(frozen=True)
class Dynamics:
    """mpe2's particle: ``dt`` [s], ``damping`` (per step), ``gain`` = sensitivity / mass."""

    dt: float = 0.1
    damping: float = 0.25
    gain: float = 5.0

    @classmethod
    def of(cls, model) -> Dynamics:
        """The dynamics of an :class:`~envs.mpe.model.MPEModel` (an env's ``scenario_model()``)."""
        return cls(model.dt, model.damping, model.sensitivity / model.mass)


def control_map(dynamics: Dynamics, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(a [steps + 1], C [steps + 1, steps])``: ``p_t = p_0 + a_t v_0 + sum_j C[t, j] u_j``."""
    keep = 1.0 - dynamics.damping
    a = np.zeros(steps + 1)
    c = np.zeros((steps + 1, steps))
    for t in range(1, steps + 1):
        a[t] = a[t - 1] + dynamics.dt * keep ** (t - 1)
        # u_j moves v_{j+1..} by gain dt keep^(s-1-j), and p_t sums v_1..v_{t-1} times dt
        for j in range(t - 1):
            c[t, j] = dynamics.dt * dynamics.gain * dynamics.dt * sum(keep ** (s - 1 - j) for s in range(j + 1, t))
    return a, c


def polygon(eps: float, sides: int, *, inner: bool) -> tuple[np.ndarray, float]:
    """``(normals [sides, 2], bound)``: the polygon ``normals @ x <= bound`` around the origin,
    inscribed in the disc of radius ``eps`` (``inner``) or circumscribed about it."""
    angles = 2 * np.pi * np.arange(sides) / sides
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return normals, eps * np.cos(np.pi / sides) - INNER_MARGIN if inner else eps


def polygon_rows(  # noqa: PLR0917 (the position's terms, then the polygon)
    a: np.ndarray,
    c: np.ndarray,
    t: int,
    position: np.ndarray,
    velocity: np.ndarray,
    centre: np.ndarray,
    normals: np.ndarray,
    bound: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(coefficients [sides, 4 steps], room [sides])``: ``p_t`` lies in the polygon ``normals @
    (x - centre) <= bound`` exactly when ``coefficients @ pushes <= room`` (``pushes``: one
    agent's push binaries, step-major, as :func:`plan_two_stages` lays them out)."""
    coefficients = np.einsum("j,sk->sjk", c[t], normals @ PUSHES.T).reshape(len(normals), -1)
    return coefficients, bound - normals @ (position + a[t] * velocity - centre)


class Rows:
    """Constraint rows ``lower <= coefficients @ x <= upper``, gathered block by block."""

    def __init__(self) -> None:
        self.coefficients: list[np.ndarray] = []
        self.lower: list[np.ndarray] = []
        self.upper: list[np.ndarray] = []

    def add(self, coefficients: np.ndarray, low, high) -> None:
        """Rows ``[R, n_vars]`` with bounds (scalars or ``[R]``)."""
        self.coefficients.append(coefficients)
        self.lower.append(np.broadcast_to(low, len(coefficients)))
        self.upper.append(np.broadcast_to(high, len(coefficients)))

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.vstack(self.coefficients), np.concatenate(self.lower), np.concatenate(self.upper)


def big_m(position: np.ndarray, velocity: np.ndarray, a: np.ndarray, c: np.ndarray, *landmarks: np.ndarray) -> float:
    """A constant that leaves every big-M row slack when its binary is off: ``|n . (p - q)|`` for
    a unit ``n``, any ``p_t`` of the agents (``position``, ``velocity``) and any landmark or agent
    ``q`` is at most ``2 sqrt(2)`` (reach + the landmarks' extent), each coordinate of a ``p_t``
    within reach of the origin."""
    reach = np.abs(position).max() + np.abs(a).max() * np.abs(velocity).max() + np.abs(c).sum(axis=1).max()
    return 2 * np.sqrt(2) * (reach + max(np.abs(q).max() for q in landmarks)) + 1.0


def two_stage_rows(  # noqa: PLR0917 (a scene: where the agent is and its two landmarks)
    a: np.ndarray,
    c: np.ndarray,
    steps: int,
    position: np.ndarray,
    velocity: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    *,
    eps_first: float,
    eps_second: float,
    visited: bool,
    inner: bool,
    sides: int,
    big: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, lower, upper)`` over one agent's variables ``[pushes (4 steps), visiting step
    (steps), done (1)]``: at most one push per step, and ``done`` -> some visiting step (unless
    ``visited``) with ``p_t`` in ``first``'s polygon at that step, and ``p_steps`` in ``second``'s.
    With ``done`` fixed at 1 these are the plan's constraints; free, ``done`` says who made it."""
    n_push = 4 * steps
    width = n_push + steps + 1
    done = width - 1
    rows = Rows()

    def within(t: int, centre: np.ndarray, eps: float, switch: int) -> None:
        """``switch`` on -> ``p_t`` in the polygon of radius ``eps`` around ``centre``."""
        coefficients, room = polygon_rows(a, c, t, position, velocity, centre, *polygon(eps, sides, inner=inner))
        coefficients = np.pad(coefficients, ((0, 0), (0, width - n_push)))
        coefficients[:, switch] = big
        rows.add(coefficients, -np.inf, room + big)

    one_push = np.zeros((steps, width))  # at most one push per step (none: stay)
    one_push[np.repeat(np.arange(steps), 4), np.arange(n_push)] = 1.0
    rows.add(one_push, 0.0, 1.0)
    within(steps, second, eps_second, done)
    for t in range(1, steps + 1):  # visiting at step t, or this row is slack
        within(t, first, eps_first, n_push + t - 1)
    some_visit = np.zeros((1, width))
    some_visit[0, n_push:done] = 1.0
    some_visit[0, done] = 0.0 if visited else -1.0
    rows.add(some_visit, 0.0, np.inf)
    return rows.stacked()


def plan_two_stages(  # noqa: PLR0917 (a scene: where the agent is and its two landmarks)
    dynamics: Dynamics,
    steps: int,
    position: np.ndarray,
    velocity: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    *,
    eps_first: float,
    eps_second: float,
    visited: bool = False,
    inner: bool = True,
    sides: int = 16,
) -> np.ndarray | None:
    """Actions ``[steps]`` (Discrete(5)) that come within ``eps_first`` of ``first`` after some
    step (unless already ``visited``) and end within ``eps_second`` of ``second`` after the last,
    from ``position`` and ``velocity`` ``[2]``; ``None`` when no such plan exists (for the
    polygon chosen by ``inner``, see the module docstring). Raises ``RuntimeError`` when the
    solver stops without deciding (it has no time limit here)."""
    if steps < 1:
        raise ValueError(f"a plan needs at least one step, got steps={steps}")
    a, c = control_map(dynamics, steps)
    position, velocity = np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
    n_push = 4 * steps  # x[4j + k]: push k at step j; then one binary per visiting step 1..steps, then done
    big = big_m(position, velocity, a, c, first, second)
    rows, lower, upper = two_stage_rows(
        a, c, steps, position, velocity, first, second,
        eps_first=eps_first, eps_second=eps_second, visited=visited, inner=inner, sides=sides, big=big,
    )  # fmt: skip
    n_vars = rows.shape[1]
    done_fixed = np.zeros(n_vars)
    done_fixed[-1] = 1.0  # the plan must do both stages
    result = milp(
        np.zeros(n_vars),  # any plan: feasibility alone is what HiGHS decides fastest
        constraints=LinearConstraint(rows, lower, upper),
        integrality=np.ones(n_vars),
        bounds=Bounds(done_fixed, 1),
    )
    if result.status == MILP_INFEASIBLE:
        return None
    if result.status != MILP_OPTIMAL:  # a failed solve proves nothing either way
        raise RuntimeError(f"HiGHS could not decide the plan (scipy milp status {result.status}: {result.message})")
    pushes = np.round(result.x[:n_push]).reshape(steps, 4)
    return np.where(pushes.any(axis=1), pushes.argmax(axis=1) + 1, STAY).astype(np.int64)


def team_bound(  # noqa: PLR0917 (a scene: where the agents are and their landmarks)
    dynamics: Dynamics,
    steps: int,
    position: np.ndarray,
    velocity: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    *,
    eps_first: float,
    eps_second: float,
    d_safe: float,
    visited: np.ndarray | None = None,
    sides: int = 16,
) -> int:
    """The most agents of a team (``position``, ``velocity``, ``first``, ``second``: ``[N, 2]``,
    agent ``i``'s own landmarks in row ``i``) that any joint Discrete(5) controls bring to visit
    their stage-1 landmark (unless ``visited``) and end the ``steps`` on their stage-2 one, while
    every pair stays ``d_safe`` apart after every step: an upper bound, since the landmark discs
    are relaxed to their circumscribed polygons and the ``d_safe`` disc between two agents to its
    inscribed one (kept out by one binary per pair, step and side). Contact forces are left out:
    ``d_safe`` apart (two radii), mpe2's softened contact pushes with at most 0.07 (an action
    with 5), and 0.01 further apart with under 1e-5. One mixed-integer program (HiGHS) that
    maximizes the count; raises ``ValueError`` when no controls keep the pairs apart (agents that
    start closer, or converging too fast) and ``RuntimeError`` when it stops undecided."""
    n = len(position)
    position, velocity = np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
    visited = np.zeros(n, dtype=bool) if visited is None else np.asarray(visited, dtype=bool)
    a, c = control_map(dynamics, steps)
    n_push = 4 * steps
    per_agent = n_push + steps + 1  # two_stage_rows' block: pushes, the visiting step, done
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    n_vars = n * per_agent + len(pairs) * steps * sides
    big = big_m(position, velocity, a, c, first, second) + d_safe
    rows = Rows()

    def block_of(i: int, coefficients: np.ndarray, width: int) -> np.ndarray:
        """``coefficients`` over the first ``width`` of agent ``i``'s variables, as rows over every variable."""
        out = np.zeros((len(coefficients), n_vars))
        out[:, i * per_agent : i * per_agent + width] = coefficients
        return out

    for i in range(n):
        agent_rows, low, high = two_stage_rows(
            a, c, steps, position[i], velocity[i], first[i], second[i],
            eps_first=eps_first, eps_second=eps_second, visited=bool(visited[i]), inner=False, sides=sides, big=big,
        )  # fmt: skip
        rows.add(block_of(i, agent_rows, per_agent), low, high)
    normals, apothem = polygon(d_safe, sides, inner=True)
    zero = np.zeros(2)
    for q, (i, j) in enumerate(pairs):
        for t in range(1, steps + 1):
            side = n * per_agent + (q * steps + t - 1) * sides  # side s: n_s . (p_i - p_j) >= apothem
            coefficients_i, room_i = polygon_rows(a, c, t, position[i], velocity[i], zero, normals, 0.0)
            coefficients_j, room_j = polygon_rows(a, c, t, position[j], velocity[j], zero, normals, 0.0)
            apart = block_of(i, coefficients_i, n_push) - block_of(j, coefficients_j, n_push)
            apart[np.arange(sides), side + np.arange(sides)] = -big
            rows.add(apart, apothem - big + room_i - room_j, np.inf)  # room_* = -n . (p_0 + a v_0)
            one_side = np.zeros((1, n_vars))
            one_side[0, side : side + sides] = 1.0
            rows.add(one_side, 1.0, np.inf)
    count = np.zeros(n_vars)
    count[[i * per_agent + n_push + steps for i in range(n)]] = -1.0
    result = milp(
        count,
        constraints=LinearConstraint(*rows.stacked()),
        integrality=np.ones(n_vars),
        bounds=Bounds(0, 1),
    )
    if result.status == MILP_INFEASIBLE:  # failing every agent is allowed: only the separation can be
        raise ValueError(f"no controls keep every pair {d_safe} apart from this scene (step 1 follows from it)")
    if result.status != MILP_OPTIMAL:
        raise RuntimeError(
            f"HiGHS could not decide the team's bound (scipy milp status {result.status}: {result.message})"
        )
    return round(-result.fun)
