"""The shield's look past one step: the braking backup, relaxed certification, cut-ins against
what the follower may actually do.

The one-step CBF check of :mod:`.shield` assumes that what one predicted step shows is all that
matters, and that other agents brake. Three things break that on Traffic-jam (a mutation audit
found them; ``tests/envs/test_traffic_jam_shield.py`` checks the invariant they protect: from a
state whose barriers are all >= 0 no agent falls back, and the next state's are >= 0 too):

1. A lane change goes on while its vehicle brakes: a follower's distance to a car cutting in
   keeps shrinking after the step, whatever the follower does. So every certified action whose
   predicted scene has a maneuver under way (``model.maneuvering``) must be *viable*: with every
   vehicle braking (``model.worst_action``) for up to ``model.lookahead_steps`` steps, no active
   agent's barrier may fall below 0 (or below its value, where it is negative already) until
   the maneuvers are over. Braking from a viable scene leads to a viable scene, so braking
   stays available all the way (the backup-set idea of backup CBFs).
2. The barrier jumps when another vehicle becomes a leader (one drawing level in the next
   lane): ``(1 - gamma) h`` can then be out of reach although nothing is unsafe. An agent left
   with no certified action first gets the actions that keep its barriers >= 0 (``gamma = 1``)
   and are viable; only with none of those does it fall back.
3. Agents choose at once: a lane change is checked against the follower braking, while the
   follower may speed up within its own mask. So each certified lane change is checked again
   with every other agent at full throttle (``model.fastest_action``, rows the main pass
   predicts too, :func:`extra_rows`): every barrier >= 0 (or no worse) after the step, and
   viable. Two agents changing lanes at once into one gap are not checked against each other
   (the named residual of the guarantee test).

Shapes as in :mod:`.kernels`: ``h`` ``[E, 1 + N*A, N, K]`` (row 0 now), ``safe`` ``[E, N, A]``
(edited in place), ``active`` ``[E, N]``. Models without ``maneuvering`` and ``select`` skip
this: their one-step prediction shows everything. A model's optional ``slack`` (an upper bound
on how much braking can still lower a barrier) lets scenes whose barriers all stay above it skip
the look ahead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import kernels

TOLERANCE = 1e-9


def extra_rows(model) -> np.ndarray:
    """``[3N, N]`` joint actions the look past one step needs, predicted in the shield's main
    pass after its candidates: for each agent ``i`` and each interacting action ``c`` (in
    order), ``i`` doing ``c`` with every other agent at ``model.fastest_action``; then for each
    ``i`` the same with ``i`` at its reference action. None for models without ``maneuvering``."""
    n = model.n_agents
    if not hasattr(model, "maneuvering"):
        return np.zeros((0, n), dtype=np.int64)
    changes = np.flatnonzero(model.interacting_actions)
    rows = np.full((n, len(changes) + 1, n), int(model.fastest_action), dtype=np.int64)
    for i in range(n):
        rows[i, : len(changes), i] = changes
        rows[i, len(changes), i] = int(model.reference_action)
    return np.concatenate([rows[:, :-1].reshape(-1, n), rows[:, -1]])


def certify(shield, predicted: Any, h: np.ndarray, safe: np.ndarray, active: np.ndarray, *, batched: bool):
    """Steps 1-3 of the module docstring on one shield pass; ``h`` includes :func:`extra_rows`."""
    model = shield.model
    if not hasattr(model, "maneuvering"):
        return
    n, n_actions = model.n_agents, model.n_actions
    changes = np.flatnonzero(shield._interacting)
    base = 1 + n * n_actions
    # 3. lane changes against followers at full throttle: others' barriers >= 0 (or no worse than
    # now, or than with the reference action) after the step
    env, agent, action = np.nonzero(safe & active[:, :, None] & shield._interacting[None, None, :])
    fast = base + agent * len(changes) + np.searchsorted(changes, action)
    reference = base + n * len(changes) + agent
    now = h[env, 0]
    floor = np.minimum(np.where(now >= 0, 0.0, now), h[env, reference])
    cut_off = ((h[env, fast] < floor - TOLERANCE) & active[env][..., None]).any(axis=(1, 2))
    safe[env[cut_off], agent[cut_off], action[cut_off]] = False
    # 1. viability of every certified action, and of each lane change's full-throttle scene
    e1, a1, c1 = np.nonzero(safe & active[:, :, None])
    rows = np.concatenate([1 + a1 * n_actions + c1, base + a1[shield._interacting[c1]] * len(changes)
                           + np.searchsorted(changes, c1[shield._interacting[c1]])])  # fmt: skip
    envs = np.concatenate([e1, e1[shield._interacting[c1]]])
    owner = np.concatenate([np.arange(e1.size), np.flatnonzero(shield._interacting[c1])])
    checked = np.zeros((rows.size, n), dtype=bool)
    checked[np.arange(rows.size), a1[owner]] = True
    checked |= active[envs] & shield._interacting[c1[owner]][:, None]
    ok = viable(shield, _rows(predicted, shield, envs, rows, batched), h[envs, rows], checked)
    bad = np.unique(owner[~ok])
    safe[e1[bad], a1[bad], c1[bad]] = False
    # 2. an agent left with nothing: the actions that keep it safe (gamma = 1), viably
    stuck = active & ~safe.any(axis=2)
    if stuck.any():
        _, _, relaxed, _, _ = kernels.check(h, active, shield._interacting, int(model.reference_action), 1.0, TOLERANCE)
        relaxed &= stuck[:, :, None] & ~shield._interacting[None, None, :]
        e2, a2, c2 = np.nonzero(relaxed)
        rows2 = 1 + a2 * n_actions + c2
        checked2 = np.zeros((rows2.size, n), dtype=bool)
        checked2[np.arange(rows2.size), a2] = True
        ok2 = viable(shield, _rows(predicted, shield, e2, rows2, batched), h[e2, rows2], checked2)
        safe[e2[ok2], a2[ok2], c2[ok2]] = True


def viable(shield, scenes: Any, h_start: np.ndarray, checked: np.ndarray) -> np.ndarray:
    """``[M]`` bool: from each of the stacked ``scenes`` ``[M, V]`` (barriers ``h_start``
    ``[M, N, K]``), everyone braking keeps the ``checked`` ``[M, N]`` agents' barriers >= 0 (no
    worse where negative) until no maneuver is under way, or ``model.lookahead_steps`` steps."""
    model = shield.model
    ok = np.ones(len(h_start), dtype=bool)
    busy = np.asarray(model.maneuvering(scenes))
    if hasattr(model, "slack"):  # barriers farther from 0 than braking can still take them: safe
        least = np.where(checked[..., None], h_start, np.inf).min(axis=(1, 2))
        busy &= least <= np.asarray(model.slack(scenes))
    live = np.flatnonzero(busy)
    if not live.size:
        return ok
    scenes, h_prev = model.select(scenes, (live,)), h_start[live]
    brake = np.full((1, model.n_agents), model.worst_action, dtype=np.int64)
    for _ in range(int(model.lookahead_steps)):
        nxt = model.select(model.predict(scenes, brake), (np.arange(live.size), np.zeros(live.size, dtype=int)))
        h_next = shield.barrier_values(nxt)
        floor = np.where(h_prev >= 0, 0.0, h_prev)  # gamma = 1: stay safe, or get no worse
        broken = ((h_next < floor - TOLERANCE) & checked[live][..., None]).any(axis=(1, 2))
        ok[live[broken]] = False
        going = ~broken & np.asarray(model.maneuvering(nxt))
        if not going.any():
            break
        live, h_prev = live[going], h_next[going]
        scenes = model.select(nxt, (np.flatnonzero(going),))
    return ok


def _rows(predicted: Any, shield, env: np.ndarray, row: np.ndarray, batched: bool):
    return shield.model.select(predicted, (env, row) if batched else (row,))


def withdraw_unviable_corrections(shield, state: Any, joint: np.ndarray, corrected: np.ndarray, safe, active) -> None:  # noqa: PLR0917
    """Step 1 for actions the CBF-QP certified (``corrected`` ``[N, A]``, one env): viability
    from the scene predicted with the corrected control; a failing one loses its correction."""
    model = shield.model
    if not corrected.any() or not (hasattr(model, "maneuvering") and hasattr(model, "select")):
        return
    n, n_actions = model.n_agents, model.n_actions
    agent, action = np.nonzero(corrected)
    rows = joint[agent * n_actions + action]
    controls = np.full((len(agent), n, len(model.control_low)), np.nan)
    controls[np.arange(len(agent)), agent] = shield.corrections[agent, action]
    after = model.predict(state, rows, controls)
    h_after = shield.barrier_values(after)
    checked = np.zeros((len(agent), n), dtype=bool)
    checked[np.arange(len(agent)), agent] = True
    checked |= active[None, :] & shield._interacting[action][:, None]
    ok = viable(shield, model.select(after, (np.arange(len(agent)),)), h_after, checked)
    safe[agent[~ok], action[~ok]] = False
    shield.corrections[agent[~ok], action[~ok]] = np.nan
