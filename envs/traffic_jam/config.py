"""Traffic-jam configuration: defaults, the Expansion preset and validation.

Units: metres, seconds, m/s, m/s^2; time limits and counters in env steps (one step is
``1 / policy_frequency`` seconds). Lanes are numbered 0 (leftmost) to ``lanes_count - 1``
(rightmost), as in highway-env; the x axis runs along the road.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

#: the discrete actions below the throttle levels (``4 + k`` is ``throttle_levels[k]``)
KEEP, LANE_LEFT, LANE_RIGHT, BRAKE = 0, 1, 2, 3
STOP_HOLD_SPEED = 0.1  # [m/s]: a vehicle braking to a stop below this stands still (no reversing)
#: how a scene is stepped: compiled kernels over arrays, or highway-env's own Road and Vehicles
BACKENDS = ("compiled", "highway")


class ConfigError(ValueError):
    """A bad Traffic-jam configuration; the message names the key."""


#: our keys, with their defaults (highway-env's own rendering/simulation keys are also accepted)
DEFAULTS: dict[str, Any] = {
    # simulator: "compiled" steps the scene with envs/traffic_jam/engine.py (highway-env's dynamics,
    # controllers and collisions as compiled loops; highway-env draws it); "highway" with
    # highway-env's Road and Vehicle objects (the reference the compiled twin is tested against)
    "backend": "compiled",
    # scenario
    "n_agents": 3,  # controlled vehicles (the paper: 3; Expansion: 6)
    "lanes_count": 4,
    "open_lane": 3,  # the one lane the broken-down vehicles leave open (the paper: the right one)
    "blocked_lanes": None,  # lanes with a broken-down vehicle; None: every lane but open_lane
    "blockage_position": 200.0,  # x of the broken-down vehicles [m]; p_road is there, on open_lane
    "destination_offset": 100.0,  # destinations: this far beyond the blockage, on open_lane [m]
    "road_margin": 60.0,  # the road ends this far beyond the destinations [m]
    "start_distance": 60.0,  # the first start row is this far behind the blockage [m]
    "start_rows": 2,  # start slots: start_rows x lanes_count; agents take random slots
    "row_spacing": 20.0,  # [m] between start rows
    "start_jitter": 3.0,  # random longitudinal offset within a slot, +- [m]
    "initial_speed": (8.0, 12.0),  # uniform range [m/s]; one draw per episode, shared by all agents
    "max_speed": 20.0,  # v_max: the highest target speed, and the speed reward's scale [m/s]
    # actions: 0 keep, 1 change left, 2 change right, 3 brake, 4.. throttle levels
    "throttle_levels": (-4.0, -2.0, 2.0, 4.0),  # target-speed changes [m/s], one action each
    "accel_limit": 3.0,  # the speed controller's acceleration bound [m/s^2]
    "brake_limit": 5.0,  # its deceleration bound [m/s^2] (the spec's a_brake)
    # episode
    "duration": 150,  # steps
    "arrival_radius": 5.0,  # arrived when the distance to the destination is below this [m]
    "wait_zone": 30.0,  # a vehicle this close behind p_road and slower than wait_speed waits [m]
    "wait_speed": 0.5,  # [m/s]
    # observation
    "obstacles_observed": 3,  # nearest broken-down vehicles in each observation
    # the paper's baseline reward: w1 |v|/v_max + w2 (-I_col) + w3 (-|p - p_dest| + c)
    "reward_weights": {"speed": 1.0, "collision": 50.0, "destination": 0.01},
    # c: the paper prints none. -100 keeps a step's reward <= 0 (w1 + w3 (c - eps) < 0), so only
    # arriving ends the cost; with a c > -95 a fast agent near its destination earns more by staying
    # on the road than by arriving (the same flaw the STL spec's bias fixes)
    "destination_constant": -100.0,
    # simulation and rendering (highway-env keys, our defaults)
    "policy_frequency": 5,  # [Hz]: one env step is 0.2 s
    "simulation_frequency": 15,  # [Hz]
    "screen_width": 900,
    "screen_height": 240,
    "scaling": 3.5,
    "centering_position": [0.5, 0.5],
}

#: the Expansion scenario: 6 agents, one more start row
EXPANSION = {"n_agents": 6, "start_rows": 3}

_REWARD_TERMS = ("speed", "collision", "destination")


def road_length(config: Mapping[str, Any]) -> float:
    """[m] the road's length: it ends ``road_margin`` beyond the destinations."""
    return float(config["blockage_position"] + config["destination_offset"] + config["road_margin"])


def _fail(key: str, message: str) -> ConfigError:
    return ConfigError(f"traffic_jam config {key!r}: {message}")


def _number(config: Mapping, key: str, *, low: float | None = None, strict: bool = False) -> float:
    value = config[key]
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise _fail(key, f"must be a finite number, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise _fail(key, f"must be {'>' if strict else '>='} {low}, got {value!r}")
    return float(value)


def _integer(config: Mapping, key: str, low: int) -> int:
    value = config[key]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _fail(key, f"must be an integer, got {value!r}")
    if value < low:
        raise _fail(key, f"must be >= {low}, got {value!r}")
    return int(value)


def validate(config: Mapping[str, Any], allowed: set[str]) -> dict[str, Any]:
    """Check a full config (defaults merged in); raise :class:`ConfigError` naming the key."""
    unknown = sorted(set(config) - allowed)
    if unknown:
        raise ConfigError(f"traffic_jam config: unknown key(s) {unknown}; known keys: {sorted(allowed)}")
    out = dict(config)
    if config["backend"] not in BACKENDS:
        raise _fail("backend", f"must be one of {list(BACKENDS)}, got {config['backend']!r}")
    if config["backend"] == "compiled" and config.get("show_trajectories"):
        raise _fail("show_trajectories", "highway-env records trajectories per frame: needs backend 'highway'")
    lanes = _integer(config, "lanes_count", 2)
    n_agents = _integer(config, "n_agents", 1)
    rows = _integer(config, "start_rows", 1)
    if n_agents > rows * lanes:
        raise _fail(
            "n_agents",
            f"{n_agents} agents do not fit in {rows * lanes} start slots (start_rows {rows} x lanes_count {lanes})",
        )
    open_lane = _integer(config, "open_lane", 0)
    if open_lane >= lanes:
        raise _fail("open_lane", f"lane {open_lane} does not exist (lanes 0..{lanes - 1})")
    blocked = config["blocked_lanes"]
    if blocked is None:
        blocked = [lane for lane in range(lanes) if lane != open_lane]
    if not isinstance(blocked, (list, tuple)) or not all(
        isinstance(b, numbers.Integral) and not isinstance(b, bool) for b in blocked
    ):
        raise _fail("blocked_lanes", f"must be a list of lane indices, got {blocked!r}")
    bad = [b for b in blocked if not 0 <= b < lanes]
    if bad:
        raise _fail("blocked_lanes", f"lanes {bad} do not exist (lanes 0..{lanes - 1})")
    if open_lane in blocked:
        raise _fail("blocked_lanes", f"contains the open lane {open_lane}")
    out["blocked_lanes"] = sorted({int(b) for b in blocked})
    for key in ("blockage_position", "destination_offset", "road_margin", "start_distance", "row_spacing"):
        _number(config, key, low=0.0, strict=True)
    _number(config, "start_jitter", low=0.0)
    if config["start_jitter"] * 2 + 5.5 > config["row_spacing"]:
        raise _fail(
            "start_jitter", "two jittered vehicles of one lane could overlap: keep 2*jitter + 5.5 <= row_spacing"
        )
    if config["start_distance"] + (rows - 1) * config["row_spacing"] >= config["blockage_position"]:
        raise _fail("start_rows", "the last start row would lie before the start of the road")
    speeds = config["initial_speed"]
    if not (isinstance(speeds, (list, tuple)) and len(speeds) == 2 and 0 <= speeds[0] <= speeds[1]):
        raise _fail("initial_speed", f"must be a range [low, high] with 0 <= low <= high, got {speeds!r}")
    max_speed = _number(config, "max_speed", low=0.0, strict=True)
    if speeds[1] > max_speed:
        raise _fail("initial_speed", f"exceeds max_speed {max_speed}")
    levels = config["throttle_levels"]
    if not isinstance(levels, (list, tuple)) or not all(
        isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in levels
    ):
        raise _fail("throttle_levels", f"must be a list of target-speed changes [m/s], got {levels!r}")
    out["throttle_levels"] = tuple(float(v) for v in levels)
    for key in ("accel_limit", "brake_limit", "arrival_radius", "wait_speed"):
        _number(config, key, low=0.0, strict=True)
    _number(config, "wait_zone", low=0.0)
    _integer(config, "duration", 1)
    _integer(config, "obstacles_observed", 0)
    policy = _integer(config, "policy_frequency", 1)
    simulation = _integer(config, "simulation_frequency", 1)
    if simulation % policy:
        raise _fail("simulation_frequency", f"must be a multiple of policy_frequency {policy}")
    weights = config["reward_weights"]
    if not isinstance(weights, Mapping) or set(weights) != set(_REWARD_TERMS):
        raise _fail("reward_weights", f"must map exactly {list(_REWARD_TERMS)} to numbers, got {weights!r}")
    for term in _REWARD_TERMS:
        _number(weights, term)
    _number(config, "destination_constant")
    return out
