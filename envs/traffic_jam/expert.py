"""A scripted expert for Traffic-jam: a zipper merge into the open lane, then full throttle.

>>> env = traffic_jam.parallel_env(n_agents=3, shield=True)
>>> policy = expert_policy(env)
>>> obs, _ = env.reset(seed=0)
>>> while env.agents:
...     obs, *_ = env.step(policy(obs))

The expert is the platform's upper reference (reports print it beside the learners). It reads
the scene (``env.snapshot()``) and the shield's action masks, and only ever picks an allowed
action. Its rules, per step:

- **Zipper.** An agent outside the open lane moves one lane toward it whenever the shield allows
  the change. Two agents beside each other in neighbouring lanes bound each other's speed (phi_i1
  counts the neighbouring lanes), so one of them drops back: the one farther from the open lane
  lets the nearer one go first.
- **Move over early, hold back in time.** Until it is in the open lane, an agent keeps to a speed
  from which it can stop ``hold_gap`` metres behind the broken-down vehicle in its lane, so it
  never stops where it can no longer turn out.
- **Then go.** In the open lane (target lane counted), the fastest throttle the shield allows.

Speeds are chosen through the discrete actions: the allowed action whose resulting target speed
is closest to the wanted speed (keep: the set-point stays; brake: 0; throttle: speed + level).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT

#: [m] the gap an agent outside the open lane keeps to the broken-down vehicle ahead of it
HOLD_GAP = 10.0
#: [m] two vehicles overlap "beside" each other when their centres are closer than a length plus this
BESIDE_GAP = 6.0
#: [m/s] a yielding agent slows to this much below the vehicle it lets go first
YIELD_MARGIN = 3.0
#: [m/s] the least speed that carries a lane change under way through (none happens standing still)
CREEP_SPEED = 2.0
#: [m/s^2] the deceleration the expert plans with (gentler than the 5 m/s^2 brake limit)
PLAN_DECELERATION = 2.5


def expert_policy(env, *, hold_gap: float = HOLD_GAP) -> Callable[[dict], dict[str, int]]:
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
        actions = {}
        for agent in live:
            i = index[agent]
            allowed = np.flatnonzero(observations[agent]["action_mask"])
            first = _in_the_way(snap, i, live_index, open_lane)
            if first:  # zipper: the agents nearer the open lane go first; drop back behind them
                wanted = max(0.0, min(float(snap.speed[j]) for j in first) - YIELD_MARGIN)
            elif snap.target_lane[i] == open_lane:  # merged (or merging): go
                wanted = max_speed
            elif snap.lane[i] != snap.target_lane[i]:  # a lane change under way: drive it through
                wanted = max(_hold_speed(snap, i, hold_gap, max_speed, snap.target_lane[i]), CREEP_SPEED)
            else:
                toward = LANE_RIGHT if open_lane > snap.target_lane[i] else LANE_LEFT
                if toward in allowed:
                    actions[agent] = int(toward)
                    continue
                wanted = _hold_speed(snap, i, hold_gap, max_speed)
            actions[agent] = _speed_action(allowed, snap, i, wanted, levels)
        return actions

    return policy


def _in_the_way(snap, i: int, live: list[int], open_lane: int) -> list[int]:
    """The agents of ``live`` that agent ``i`` lets go first (the zipper): those in the
    neighbouring lane toward the open lane (current or target lane) that overlap ``i`` along the
    road, give or take :data:`BESIDE_GAP`. Beside each other, each of two cars bounds the other's
    speed (phi_i1 counts the neighbouring lanes) and neither can move over; the one nearer the
    open lane does not cross the other's path, so it goes first. Nearer: a strict order, so two
    agents never wait for each other."""

    def distance(j: int) -> int:  # lane changes to come; one under way counts from its current lane
        return abs(int(snap.lane[j]) - open_lane)

    out = []
    for j in live:
        if j == i or distance(j) != distance(i) - 1:
            continue
        reach = (snap.length[i] + snap.length[j]) / 2 + BESIDE_GAP
        if abs(snap.position[j, 0] - snap.position[i, 0]) < reach:
            out.append(j)
    return out


def _hold_speed(snap, i: int, hold_gap: float, max_speed: float, lane: int | None = None) -> float:
    """[m/s] the speed from which agent ``i`` stops ``hold_gap`` behind the vehicle ahead of it in
    ``lane`` (default: its own), or behind where that one stops if it is an agent braking at
    :data:`PLAN_DECELERATION`; ``max_speed`` if none is ahead. Room to turn out later."""
    x = snap.position[i, 0]
    front = x + snap.length[i] / 2
    lane = snap.lane[i] if lane is None else lane
    ahead = snap.active & ((snap.lane == lane) | (snap.target_lane == lane)) & (snap.position[:, 0] > x)
    ahead[i] = False
    if not ahead.any():
        return max_speed
    stops = snap.position[ahead, 0] - snap.length[ahead] / 2 + snap.speed[ahead] ** 2 / (2 * PLAN_DECELERATION)
    room = max(float(np.min(stops)) - front - hold_gap, 0.0)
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
