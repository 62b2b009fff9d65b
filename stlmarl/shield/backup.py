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
   stays available all the way (the backup-set idea of backup CBFs). A vehicle still changing
   lanes (``model.maneuvering_agents``) goes on sideways whatever its agent commands (up to 45
   degrees at a crawl), so every action that leaves it changing lanes, not just a lane change,
   answers for the other agents' barriers too: those its braking keeps admissible (after the
   step and along the look ahead) must stay admissible under the action. Without that, a car
   creeping at 45 degrees beside a standing one in the next lane led it, step by step, to
   where even braking broke the standing car's barrier: a fallback from a state whose barriers
   all held (six agents, seed 5081369, pinned in ``tests/envs/test_traffic_jam_shield.py``).
2. The barrier jumps when another vehicle becomes a leader (one drawing level in the next
   lane): ``(1 - gamma) h`` can then be out of reach although nothing is unsafe. An agent left
   with no certified action first gets the actions that keep its barriers >= 0 (``gamma = 1``)
   and are viable; only with none of those does it fall back.
3. Agents choose at once: a lane change is checked against the follower braking, while the
   follower may speed up within its own mask. So each certified lane change, and each
   certified action that leaves its vehicle changing lanes (braking aside: the backup), is
   checked again with every other agent taking its fastest allowed non-interacting action (a
   lane change once more with each other agent's certified lane change taken at the same
   time): all barriers >= 0, or no worse than now or than with the owner's reference action
   (keeping lane and speed for a lane change, braking otherwise), after the step, and viable.
   Without the second kind, two cars finishing lane changes side by side, one speeding up, the
   other keeping its speed, each certified against the other braking, together broke a barrier
   (six agents, seed 22, pinned too). Pairing those with the others' lane changes as well
   found nothing more on 1,000 expert episodes (six agents and Expansion, 500 seeds each) and
   cost 40% more look ahead, so it is not done.

Shapes as in :mod:`.kernels`: ``h`` ``[E, 1 + N*A, N, K]`` (row 0 now), ``safe`` ``[E, N, A]``
(edited in place), ``active`` ``[E, N]``. Models without ``maneuvering``,
``maneuvering_agents``, ``select`` and ``rollout`` skip this: their one-step prediction shows
everything. A model that also offers ``lookahead`` and ``lookahead_signals`` (the signals
after every step of the look ahead, in one compiled call) has it run at compiled speed. A
model's optional ``slack`` (an upper bound on how much braking can still lower a barrier) lets
scenes whose barriers all stay above it skip the look ahead.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from . import kernels

TOLERANCE = 1e-9


def certify(  # noqa: PLR0917
    shield, current: Any, predicted: Any, h: np.ndarray, safe: np.ndarray, active: np.ndarray, *, batched: bool
):
    """Steps 1-3 of the module docstring on one shield pass (``current``: the state or the
    stacked states the pass predicted from)."""
    model = shield.model
    if not _looks_ahead(model):
        return
    sideways = _sideways(shield, predicted, batched)
    _withdraw_unviable(shield, predicted, h, safe, active, sideways, batched)
    stuck = active & ~safe.any(axis=2)  # [E, N]: no certified action left
    if stuck.any():
        _, _, relaxed, _, _ = kernels.check(
            h, active, shield._interacting, int(model.reference_action), 1.0, shield.cut_in_margin, TOLERANCE
        )
        relaxed &= stuck[:, :, None]
        _withdraw_unviable(shield, predicted, h, relaxed, active, sideways, batched)
        safe |= relaxed
    _check_cut_ins(shield, current, predicted, h, safe, active, sideways, batched)


def _sideways(shield, predicted: Any, batched: bool) -> np.ndarray:
    """``[E, N, A]`` bool: agent ``i``'s vehicle is still changing lanes after taking the
    non-interacting action ``a`` (``model.maneuvering_agents`` of row ``1 + i*A + a``). Such an
    action moves the vehicle sideways, toward others, as a lane change does."""
    model = shield.model
    n, n_actions = model.n_agents, model.n_actions
    moving = np.asarray(model.maneuvering_agents(predicted))  # [(E,) 1 + N*A, N]
    moving = moving if batched else moving[None]
    rows = moving[:, 1:].reshape(len(moving), n, n_actions, n)
    return rows[:, np.arange(n), :, np.arange(n)].transpose(1, 0, 2) & ~shield._interacting


def _looks_ahead(model) -> bool:
    return all(hasattr(model, name) for name in ("maneuvering", "maneuvering_agents", "select", "rollout"))


def _floor(h: np.ndarray) -> np.ndarray:
    """The least admissible barrier value on the way (gamma = 1): 0, or ``h`` where it is
    negative already (no worse)."""
    return np.where(h >= 0, 0.0, h)


def _answering(agent: np.ndarray, action: np.ndarray, active: np.ndarray, interacting: np.ndarray) -> np.ndarray:
    """``[M, N]`` bool: the agents whose barriers a row answers for: its own agent's, and for a
    lane change every active agent's (``active`` ``[M, N]``: each row's env)."""
    checked = active & interacting[action][:, None]
    checked[np.arange(agent.size), agent] = True
    return checked


#: look-ahead steps predicted per compiled call: rows that settle early waste at most this many
#: steps; the fewer calls, the less Python per look ahead (most lane changes settle in 5-8)
CHUNK_STEPS = 5


def viable(shield, scenes: Any, h_start: np.ndarray, checked: np.ndarray) -> np.ndarray:
    """``[M]`` bool: from each of the stacked ``scenes`` ``[M, V]`` (barriers ``h_start``
    ``[M, N, K]``), everyone braking keeps the ``checked`` ``[M, N]`` agents' barriers >= 0 (no
    worse where negative) until no maneuver is under way, or ``model.lookahead_steps`` steps.
    Step by step: a row fails at the first step that breaks a barrier, and passes at the first
    step with no maneuver left (or at the last). With the model's compiled look ahead
    (``model.lookahead``, and ``shield.lookahead_program``: the barriers compiled to its
    signals) each row is rolled exactly as far as it needs, in one call, and
    :func:`.kernels.lookahead_ok` judges the steps; otherwise the steps come
    :data:`CHUNK_STEPS` at a time (``model.rollout``, :meth:`~.shield.Shield.barrier_values`).
    Both give the same verdicts (``tests/envs/test_traffic_jam_shield.py``)."""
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
    program = shield.lookahead_program
    if program is not None:  # the model's compiled look ahead, the barriers in the same loops
        signals, steps = model.lookahead(scenes, model.worst_action, model.lookahead_steps)
        h_prev, checked = np.ascontiguousarray(h_prev), np.ascontiguousarray(checked[live])
        ok[live] = kernels.lookahead_ok(*program.arguments, signals, steps, h_prev, checked, TOLERANCE)
        return ok
    done = 0
    while live.size and done < model.lookahead_steps:
        steps = min(CHUNK_STEPS, int(model.lookahead_steps) - done)
        path = model.rollout(scenes, model.worst_action, steps)  # [M, steps, V]
        h_path = shield.barrier_values(path)  # [M, steps, N, K]
        h_before = np.concatenate([h_prev[:, None], h_path[:, :-1]], axis=1)
        broken = ((h_path < _floor(h_before) - TOLERANCE) & checked[live][:, None, :, None]).any(axis=(2, 3))
        stop = broken | ~np.asarray(model.maneuvering(path))  # [M, steps]
        stopped = stop.any(axis=1)
        at = np.argmax(stop, axis=1)  # the first stopping step
        ok[live[stopped & broken[np.arange(live.size), at]]] = False
        going = np.flatnonzero(~stopped)
        live, h_prev = live[going], h_path[going, -1]
        scenes = model.select(path, (going, np.full(going.size, steps - 1)))
        done += steps
    return ok


def _rows(predicted: Any, shield, env: np.ndarray, row: np.ndarray, batched: bool):
    return shield.model.select(predicted, (env, row) if batched else (row,))


def _withdraw_unviable(shield, predicted, h, safe, active, sideways, batched) -> None:  # noqa: PLR0917
    """Step 1: ``safe`` rows whose predicted scene is not viable become unsafe (in place). A
    row answers for its own agent's barriers (an agent in trouble whatever ``i`` does must not
    take ``i``'s braking away), a lane change for every active agent's: what it does to others
    can show only steps later, when the car has come over. A row whose agent's vehicle is still
    changing lanes after the step also answers for the others its braking spares
    (:func:`_spared_by_braking`), from the first step on."""
    model = shield.model
    env, agent, action = np.nonzero(safe & active[:, :, None])
    if not env.size:
        return
    row = 1 + agent * model.n_actions + action
    checked = _answering(agent, action, active[env], shield._interacting)
    ok = np.ones(env.size, dtype=bool)
    m = np.flatnonzero(sideways[env, agent, action])  # a lane change answers for everyone already
    if m.size:
        pairs, which = np.unique(np.stack([env[m], agent[m]], axis=1), axis=0, return_inverse=True)
        extra = _spared_by_braking(shield, predicted, h, pairs[:, 0], pairs[:, 1], active, batched)[which.ravel()]
        ok[m] = ~((h[env[m], row[m]] < _floor(h[env[m], 0]) - TOLERANCE) & extra[..., None]).any(axis=(1, 2))
        checked[m] |= extra
    live = np.flatnonzero(ok)
    scenes = _rows(predicted, shield, env[live], row[live], batched)  # the rows still in, once
    ok[live] = viable(shield, scenes, h[env[live], row[live]], checked[live])
    safe[env[~ok], agent[~ok], action[~ok]] = False


def _spared_by_braking(shield, predicted, h, env, agent, active, batched) -> np.ndarray:  # noqa: PLR0917
    """``[P, N]`` bool: for each pair ``(env[p], agent[p])``, the other active agents whose
    barriers stay admissible (>= 0, or no worse where negative) when that agent brakes: after
    the step and along the look ahead, each judged alone (one copy of the braking row per other
    agent, so that one agent in trouble anyway does not hide another)."""
    model = shield.model
    n, pairs = model.n_agents, env.size
    row = 1 + agent * model.n_actions + int(model.worst_action)
    copy_env, copy_row, other = np.repeat(env, n), np.repeat(row, n), np.tile(np.arange(n), pairs)
    alone = np.zeros((pairs * n, n), dtype=bool)
    alone[np.arange(pairs * n), other] = True
    scenes = _rows(predicted, shield, copy_env, copy_row, batched)
    ahead = viable(shield, scenes, h[copy_env, copy_row], alone).reshape(pairs, n)
    first = (h[env, row] >= _floor(h[env, 0]) - TOLERANCE).all(axis=2)  # [P, N]
    spared = ahead & first & active[env]
    spared[np.arange(pairs), agent] = False
    return spared


class _CutIns(NamedTuple):
    """The rows step 3 checks, for every env of the pass at once. Certified action ``c`` is
    agent ``agent[c]`` of env ``env[c]`` taking ``action[c]`` (a lane change, or an action that
    leaves its vehicle changing lanes), in ``np.nonzero`` order. Row ``q`` is the action
    ``owner[q]`` with the others at their fastest allowed (and, past each env's first rows, a lane
    change with one other agent's lane change too), predicted in scene ``scene[q]`` (env
    ``envs[scene[q]]``; ``envs``: the pass's envs with an owner) as its row ``row[q]`` of
    ``joint`` ``[M, W, N]``; the same with the owner's reference action instead (keep lane and
    speed for a lane change, braking for the rest) is row ``row[q] + size[scene[q]]``. Each
    scene's rows are padded to ``W`` with its first."""

    env: np.ndarray
    envs: np.ndarray
    agent: np.ndarray
    action: np.ndarray
    owner: np.ndarray
    scene: np.ndarray
    row: np.ndarray
    size: np.ndarray
    joint: np.ndarray


def _cut_in_rows(model, speeds: np.ndarray, safe: np.ndarray, active: np.ndarray, interacting, owners) -> _CutIns:  # noqa: PLR0917
    """The joint actions step 3 checks (``speeds`` ``[E, 1 + N*A, V]`` predicted, ``safe`` and
    ``owners`` ``[E, N, A]`` (the certified actions checked), ``active`` ``[E, N]``), every env in
    one set of array operations: per env, as one env alone would give them."""
    n, n_actions = model.n_agents, model.n_actions
    agents_axis = np.arange(n)
    own = speeds[:, 1:].reshape(len(speeds), n, n_actions, -1)[:, agents_axis, :, agents_axis]  # [N, E, A]
    own = np.round(own.transpose(1, 0, 2), 9)  # near-ties (actions capped at the same speed) go to the first action
    calm = safe & ~interacting
    fastest = np.where(calm.any(axis=2), np.argmax(np.where(calm, own, -np.inf), axis=2), model.worst_action)
    fastest = np.where(active, fastest, model.worst_action)  # [E, N]
    env, agent, action = np.nonzero(owners)
    changes = np.flatnonzero(interacting[action])  # the owners' rows that are lane changes
    # each lane change again with each other agent's lane change in the same env at the same time
    first, second = np.nonzero(
        (env[changes][:, None] == env[changes][None, :]) & (agent[changes][:, None] != agent[changes][None, :])
    )
    owner = np.concatenate([np.arange(env.size), changes[first]])
    partner = np.concatenate([np.full(env.size, -1), changes[second]])
    order = np.argsort(env[owner], kind="stable")  # per env: its owners' rows, then its pairs
    owner, partner = owner[order], partner[order]
    row_env = env[owner]
    envs, scene, size = np.unique(row_env, return_inverse=True, return_counts=True)
    scene = scene.ravel()
    starts = np.cumsum(size) - size
    row = np.arange(owner.size) - starts[scene]
    change = fastest[row_env]  # [Q, N]
    paired = np.flatnonzero(partner >= 0)
    change[paired, agent[partner[paired]]] = action[partner[paired]]
    reference = change.copy()
    rows = np.arange(owner.size)
    change[rows, agent[owner]] = action[owner]
    fallback = np.where(interacting[action], int(model.reference_action), int(model.worst_action))
    reference[rows, agent[owner]] = fallback[owner]
    width = 2 * int(size.max())
    joint = np.repeat(change[starts][:, None, :], width, axis=1)  # [M, W, N]: padded with each scene's first
    joint[scene, row] = change
    joint[scene, row + size[scene]] = reference
    return _CutIns(env, envs, agent, action, owner, scene, row, size, joint)


def _check_cut_ins(shield, current, predicted, h, safe, active, sideways, batched) -> None:  # noqa: PLR0917
    """Step 3: each certified interacting action again, and each action but braking that leaves
    its agent's vehicle changing lanes, the others at their fastest allowed: every active agent must keep
    its barriers >= 0 (or no worse than now, or than with the owner's reference action instead)
    after the step, and viably. Every env of the pass in one prediction and one look ahead."""
    model = shield.model
    interacting = shield._interacting
    braking = np.arange(model.n_actions) == model.worst_action  # the backup: no worse than itself
    owners = safe & (interacting | (sideways & ~braking)) & active[:, :, None]
    if not owners.any():
        return
    speeds = np.asarray(predicted.speed if batched else predicted.speed[None])  # [E, 1 + N*A, V]
    plan = _cut_in_rows(model, speeds, safe, active, interacting, owners)
    scenes = model.select(current if batched else model.stack([current]), (plan.envs,))
    after = model.predict(scenes, plan.joint)  # [M, W, V]: scene m's rows
    h_after = shield.barrier_values(after)  # [M, W, N, K]
    h_change = h_after[plan.scene, plan.row]
    h_reference = h_after[plan.scene, plan.row + plan.size[plan.scene]]
    env = plan.envs[plan.scene]
    floor = np.minimum(_floor(h[env, 0]), h_reference)
    checked = active[env]
    ok = ~((h_change < floor - TOLERANCE) & checked[..., None]).any(axis=(1, 2))
    ok &= ~np.isin(plan.owner, plan.owner[~ok])  # an action whose row failed after one step is out
    live = np.flatnonzero(ok)
    ok[live] = viable(shield, model.select(after, (plan.scene[live], plan.row[live])), h_change[live], checked[live])
    bad = np.unique(plan.owner[~ok])
    safe[plan.env[bad], plan.agent[bad], plan.action[bad]] = False


def withdraw_unviable_corrections(shield, state: Any, joint: np.ndarray, corrected: np.ndarray, safe, active) -> None:  # noqa: PLR0917
    """Step 1 for actions the CBF-QP certified (``corrected`` ``[N, A]``, one env): viability
    from the scene predicted with the corrected control; a failing one loses its correction."""
    model = shield.model
    if not corrected.any() or not _looks_ahead(model):
        return
    n, n_actions = model.n_agents, model.n_actions
    agent, action = np.nonzero(corrected)
    rows = joint[agent * n_actions + action]
    controls = np.full((len(agent), n, len(model.control_low)), np.nan)
    controls[np.arange(len(agent)), agent] = shield.corrections[agent, action]
    after = model.predict(state, rows, controls)
    h_after = shield.barrier_values(after)
    checked = _answering(agent, action, np.repeat(active[None, :], len(agent), axis=0), shield._interacting)
    ok = viable(shield, model.select(after, (np.arange(len(agent)),)), h_after, checked)
    safe[agent[~ok], action[~ok]] = False
    shield.corrections[agent[~ok], action[~ok]] = np.nan
