"""A scripted expert for Traffic-jam: a zipper merge into the open lane, then full throttle.

>>> env = traffic_jam.parallel_env(n_agents=3, shield=True)
>>> policy = expert_policy(env)
>>> obs, _ = env.reset(seed=0)
>>> while env.agents:
...     obs, *_ = env.step(policy(obs))

The expert is the platform's upper reference (reports print it beside the learners). It reads
the scene (``env.snapshot()``) and the shield's action masks, and only ever picks an allowed
action. Its rules, per step:

- **Zipper, in road order.** Along neighbouring lanes a car bounds the speed of the cars behind
  it (phi_i1 counts those lanes), so a car never passes one ahead of it in the next lane: the
  order in which cars enter the open lane is their order along the road. Each agent lets the
  agents in a neighbouring lane ahead of it go first (level ones: the one nearer the open lane)
  and stays ``yield_gap`` metres behind where they would stop, room for them to move in.
- **Move over early, hold back in time.** An agent outside the open lane moves one lane toward
  it whenever the shield allows the change; until it is there, it keeps to a speed from which it
  can stop ``hold_gap`` metres behind the vehicle ahead in its target lane, so it never stops
  where it can no longer turn out. A lane change under way creeps on at :data:`CREEP_SPEED`.
- **Then go.** In the open lane (target lane counted), as fast as the shield allows.

Speeds are chosen through the discrete actions: the allowed action whose resulting target speed
is closest to the wanted speed (keep: the set-point stays; brake: 0; throttle: speed + level).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT

#: [m] the gap an agent outside the open lane keeps to the broken-down vehicle ahead of it
HOLD_GAP = 10.0
#: [m] two vehicles closer than this along the road are level: the one nearer the open lane goes first
LEVEL_GAP = 1.0
#: [m] the gap along the road an agent leaves behind a vehicle it lets go first: room to move in
#: (measured on Expansion, 40 seeds: 8 m 42%, 12 m 83%, 16 m 91% of agents arriving, 18 m 88%)
YIELD_GAP = 16.0
#: [m/s] the least speed that carries a lane change under way through (none happens standing still)
CREEP_SPEED = 2.0
#: [m/s] at or below this an agent stands (for :func:`_held`)
STANDING_SPEED = 0.1
#: [m/s^2] the deceleration the expert plans with (gentler than the 5 m/s^2 brake limit)
PLAN_DECELERATION = 2.5


def expert_policy(env, *, hold_gap: float = HOLD_GAP, yield_gap: float = YIELD_GAP) -> Callable[[dict], dict[str, int]]:
    """The expert for a shielded Traffic-jam env (``parallel_env(n_agents=N, shield=True)``):
    returns ``policy(observations) -> {agent: action}`` for the agents of ``observations`` still
    in ``env.agents`` (each ``{"observation", "action_mask"}``, as the shielded env gives them)."""
    inner = getattr(env, "env", None)
    core = getattr(inner, "core", None)
    if core is None or not hasattr(env, "shield"):
        raise TypeError("expert_policy needs a shielded Traffic-jam env: traffic_jam.parallel_env(shield=True)")
    config = core.config
    open_lane = int(config["open_lane"])
    levels = np.asarray(config["throttle_levels"], dtype=np.float64)
    max_speed = float(config["max_speed"])
    index = inner.agent_index

    def policy(observations: dict) -> dict[str, int]:
        snap = env.snapshot()
        live = [a for a in observations if a in env.agents]  # a finished agent's last observation stays out
        live_index = [index[a] for a in live]
        held = {index[a] for a in live if _held(observations[a]["action_mask"], snap, index[a], levels)}
        actions = {}
        for agent in live:
            i = index[agent]
            allowed = np.flatnonzero(observations[agent]["action_mask"])
            toward = LANE_RIGHT if open_lane > snap.target_lane[i] else LANE_LEFT
            if snap.target_lane[i] != open_lane and snap.lane[i] == snap.target_lane[i] and toward in allowed:
                actions[agent] = int(toward)  # move over early
                continue
            # the zipper: stay far enough behind the cars that go first to let them in
            first = np.zeros_like(snap.active)
            first[[j for j in _in_the_way(snap, i, live_index, open_lane) if j not in held]] = True
            wanted = _stop_behind(snap, i, first, yield_gap, max_speed)
            if snap.target_lane[i] != open_lane:  # hold back in time: room to turn out later
                wanted = min(wanted, _hold_speed(snap, i, hold_gap, max_speed, snap.target_lane[i]))
                if snap.lane[i] != snap.target_lane[i]:  # a lane change under way: drive it through
                    wanted = max(wanted, CREEP_SPEED)
            actions[agent] = _speed_action(allowed, snap, i, wanted, levels)
        return actions

    return policy


def _held(mask: np.ndarray, snap, i: int, levels: np.ndarray) -> bool:
    """Agent ``i`` stands and the shield lets it do nothing that would move it (no throttle
    level above 0, a kept set-point of 0): it cannot go first, so nobody waits for it. (A car
    stopped at 45 degrees mid-change beside one that waits for it would otherwise hold both for
    good: its next move would bring its corner too near the other.)"""
    if snap.speed[i] > STANDING_SPEED:
        return False
    allowed = np.flatnonzero(mask)
    rises = [a for a in allowed if a > BRAKE and levels[a - BRAKE - 1] > 0]
    return not rises and not (KEEP in allowed and snap.target_speed[i] > STANDING_SPEED)


def _in_the_way(snap, i: int, live: list[int], open_lane: int) -> list[int]:
    """The agents of ``live`` that go before agent ``i`` (the zipper): those in a neighbouring
    lane (current or target lanes one apart) ahead of it by more than :data:`LEVEL_GAP`, or level
    with it and nearer the open lane. Along neighbouring lanes each car bounds the speed of the
    cars behind it (phi_i1 counts those lanes; beside each other, both bound each other), so the
    one behind can never pass the one ahead: the car ahead goes first, whichever lane it is in,
    and the car behind leaves it room to move in. The order is strict: no two agents wait for
    each other."""

    def distance(j: int) -> int:  # lane changes to come; one under way counts from its current lane
        return abs(int(snap.lane[j]) - open_lane)

    low, high = sorted((int(snap.lane[i]), int(snap.target_lane[i])))
    out = []
    for j in live:
        j_low, j_high = sorted((int(snap.lane[j]), int(snap.target_lane[j])))
        apart = j_low > high + 1 or j_high < low - 1
        nested = (low <= j_low and j_high <= high) or (j_low <= low and high <= j_high)
        if j == i or apart or nested:
            continue  # two or more lanes apart, or in one lane (the shield keeps that gap)
        ahead = snap.position[j, 0] - snap.position[i, 0]
        if ahead > LEVEL_GAP or (abs(ahead) <= LEVEL_GAP and distance(j) < distance(i)):
            out.append(j)
    return out


def _hold_speed(snap, i: int, hold_gap: float, max_speed: float, lane: int) -> float:
    """[m/s] the speed from which agent ``i`` stops ``hold_gap`` behind the vehicles ahead of it in
    ``lane`` (see :func:`_stop_behind`). Room to turn out later."""
    in_lane = (snap.lane == lane) | (snap.target_lane == lane)
    ahead = snap.active & in_lane & (snap.position[:, 0] > snap.position[i, 0])
    return _stop_behind(snap, i, ahead, hold_gap, max_speed)


def _stop_behind(snap, i: int, ahead: np.ndarray, gap: float, max_speed: float) -> float:
    """[m/s] the speed from which agent ``i`` stops ``gap`` [m] (along the road) behind the
    vehicles of the mask ``ahead``, or behind where they stop braking at
    :data:`PLAN_DECELERATION` if they move; ``max_speed`` if there are none."""
    ahead = ahead.copy()
    ahead[i] = False
    if not ahead.any():
        return max_speed
    front = snap.position[i, 0] + snap.length[i] / 2
    stops = snap.position[ahead, 0] - snap.length[ahead] / 2 + snap.speed[ahead] ** 2 / (2 * PLAN_DECELERATION)
    room = max(float(np.min(stops)) - front - gap, 0.0)
    return min(max_speed, float(np.sqrt(2 * PLAN_DECELERATION * room)))


def _speed_action(allowed: np.ndarray, snap, i: int, wanted: float, levels: np.ndarray) -> int:
    """The allowed speed action (keep, brake or a throttle level) whose target speed is closest to
    ``wanted`` [m/s]; a lane change only if nothing else is allowed."""
    speed, set_point = float(snap.speed[i]), float(snap.target_speed[i])
    best, best_error = None, np.inf
    for action in allowed:
        if action == KEEP:
            result = set_point
        elif action == BRAKE:
            result = 0.0
        elif action > BRAKE:
            result = speed + levels[action - BRAKE - 1]
        else:
            continue
        error = abs(result - wanted)
        if error < best_error:
            best, best_error = int(action), error
    return best if best is not None else int(allowed[0])
