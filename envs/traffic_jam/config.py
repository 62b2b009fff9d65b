"""Traffic-jam configuration: defaults, the Expansion preset and validation.

Units: metres, seconds, m/s, m/s^2; time limits and counters in env steps (one step is
``1 / policy_frequency`` seconds). Lanes are numbered 0 (leftmost) to ``lanes_count - 1``
(rightmost), as in highway-env; the x axis runs along the road.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import field
from typing import Annotated, Any, Literal

from pydantic import Field
from pydantic.dataclasses import dataclass

from stlmarl.checks import (
    STRICT,
    ConfigError,
    Finite,
    NonNegativeInt,
    PositiveFinite,
    PositiveInt,
    check,
    key_path,
)

#: the discrete actions below the throttle levels (``4 + k`` is ``throttle_levels[k]``)
KEEP, LANE_LEFT, LANE_RIGHT, BRAKE = 0, 1, 2, 3
STOP_HOLD_SPEED = 0.1  # [m/s]: a vehicle braking to a stop below this stands still (no reversing)
#: how a scene is stepped: compiled kernels over arrays, or highway-env's own Road and Vehicles
BACKENDS = ("compiled", "highway")
NonNegativeFinite = Annotated[float, Field(ge=0, allow_inf_nan=False)]
SpeedRange = Annotated[list[NonNegativeFinite], Field(min_length=2, max_length=2)]


@dataclass(config=STRICT, kw_only=True)
class TrafficJamConfig:
    """Traffic-jam's keys, each with its type, bounds and default (the schema :func:`validate`
    checks; highway-env's own rendering and simulation keys are accepted besides). A sequence's
    default is a tuple: it is not shared between configs."""

    # simulator: "compiled" steps the scene with envs/traffic_jam/engine.py (highway-env's dynamics,
    # controllers and collisions as compiled loops; highway-env draws it); "highway" with
    # highway-env's Road and Vehicle objects (the reference the compiled twin is tested against)
    backend: Literal[BACKENDS] = "compiled"
    # scenario
    n_agents: PositiveInt = 3  # controlled vehicles (the paper: 3; Expansion: 6)
    lanes_count: Annotated[int, Field(ge=2)] = 4
    open_lane: NonNegativeInt = 3  # the one lane the broken-down vehicles leave open (the paper: the right one)
    blocked_lanes: list[NonNegativeInt] | None = None  # None: every lane but open_lane
    blockage_position: PositiveFinite = 200.0  # x of the broken-down vehicles [m]; p_road is there, on open_lane
    destination_offset: PositiveFinite = 100.0  # destinations: this far beyond the blockage, on open_lane [m]
    road_margin: PositiveFinite = 60.0  # the road ends this far beyond the destinations [m]
    start_distance: PositiveFinite = 60.0  # the first start row is this far behind the blockage [m]
    start_rows: PositiveInt = 2  # start slots: start_rows x lanes_count; agents take random slots
    row_spacing: PositiveFinite = 20.0  # [m] between start rows
    start_jitter: NonNegativeFinite = 3.0  # random longitudinal offset within a slot, +- [m]
    # uniform range [m/s]; one draw per episode, shared by all agents
    initial_speed: SpeedRange = (8.0, 12.0)
    max_speed: PositiveFinite = 20.0  # v_max: the highest target speed, and the speed reward's scale [m/s]
    # actions: 0 keep, 1 change left, 2 change right, 3 brake, 4.. throttle levels
    throttle_levels: list[Finite] = (-4.0, -2.0, 2.0, 4.0)  # target-speed changes [m/s]
    accel_limit: PositiveFinite = 3.0  # the speed controller's acceleration bound [m/s^2]
    brake_limit: PositiveFinite = 5.0  # its deceleration bound [m/s^2] (the spec's a_brake)
    # episode
    duration: PositiveInt = 150  # steps
    arrival_radius: PositiveFinite = 5.0  # arrived when the distance to the destination is below this [m]
    wait_zone: NonNegativeFinite = 30.0  # a vehicle this close behind p_road and slower than wait_speed waits [m]
    wait_speed: PositiveFinite = 0.5  # [m/s]
    # observation
    obstacles_observed: NonNegativeInt = 3  # nearest broken-down vehicles in each observation
    # the paper's baseline reward: w1 |v|/v_max + w2 (-I_col) + w3 (-|p - p_dest| + c)
    reward_weights: dict[str, Finite] = field(
        default_factory=lambda: {"speed": 1.0, "collision": 50.0, "destination": 0.01}
    )
    # c: the paper prints none. -100 keeps a step's reward <= 0 (w1 + w3 (c - eps) < 0), so only
    # arriving ends the cost; with a c > -95 a fast agent near its destination earns more by staying
    # on the road than by arriving (the same flaw the STL spec's bias fixes)
    destination_constant: Finite = -100.0
    # simulation and rendering (highway-env keys, our defaults)
    policy_frequency: PositiveInt = 5  # [Hz]: one env step is 0.2 s
    simulation_frequency: PositiveInt = 15  # [Hz]
    screen_width: PositiveInt = 900
    screen_height: PositiveInt = 240
    scaling: PositiveFinite = 3.5
    centering_position: list[Finite] = field(default_factory=lambda: [0.5, 0.5])


#: our keys, with their defaults (:class:`TrafficJamConfig`)
DEFAULTS: dict[str, Any] = dataclasses.asdict(TrafficJamConfig())

#: the Expansion scenario: 6 agents, one more start row
EXPANSION = {"n_agents": 6, "start_rows": 3}

_REWARD_TERMS = ("speed", "collision", "destination")


def road_length(config: Mapping[str, Any]) -> float:
    """[m] the road's length: it ends ``road_margin`` beyond the destinations."""
    return float(config["blockage_position"] + config["destination_offset"] + config["road_margin"])


def _fail(key: str, message: str) -> ConfigError:
    return ConfigError(key_path("traffic_jam", key), message)


def validate(config: Mapping[str, Any], allowed: set[str]) -> dict[str, Any]:
    """Check a full config (defaults merged in): each key's type and bounds
    (:class:`TrafficJamConfig`), then the keys against each other; raise :class:`ConfigError`
    naming the key (``traffic_jam.n_agents: must be >= 1, got 0``)."""
    unknown = sorted(set(config) - allowed)
    if unknown:
        raise _fail(unknown[0], f"unknown key; allowed: {', '.join(sorted(allowed))}")
    # a sequence may come as a tuple (the defaults) or a list (YAML)
    ours = {key: list(value) if isinstance(value, tuple) else value for key, value in config.items() if key in DEFAULTS}
    check(TrafficJamConfig, ours, "traffic_jam", error=ConfigError)
    out = dict(config)
    if config["backend"] == "compiled" and config.get("show_trajectories"):
        raise _fail("show_trajectories", "highway-env records trajectories per frame: needs backend 'highway'")
    lanes, n_agents, rows = config["lanes_count"], config["n_agents"], config["start_rows"]
    if n_agents > rows * lanes:
        raise _fail(
            "n_agents",
            f"{n_agents} agents do not fit in {rows * lanes} start slots (start_rows {rows} x lanes_count {lanes})",
        )
    open_lane = config["open_lane"]
    if open_lane >= lanes:
        raise _fail("open_lane", f"lane {open_lane} does not exist (lanes 0..{lanes - 1})")
    blocked = config["blocked_lanes"]
    if blocked is None:
        blocked = [lane for lane in range(lanes) if lane != open_lane]
    bad = [b for b in blocked if not 0 <= b < lanes]
    if bad:
        raise _fail("blocked_lanes", f"lanes {bad} do not exist (lanes 0..{lanes - 1})")
    if open_lane in blocked:
        raise _fail("blocked_lanes", f"contains the open lane {open_lane}")
    out["blocked_lanes"] = sorted({int(b) for b in blocked})
    if config["start_jitter"] * 2 + 5.5 > config["row_spacing"]:
        raise _fail(
            "start_jitter", "two jittered vehicles of one lane could overlap: keep 2*jitter + 5.5 <= row_spacing"
        )
    if config["start_distance"] + (rows - 1) * config["row_spacing"] >= config["blockage_position"]:
        raise _fail("start_rows", "the last start row would lie before the start of the road")
    low, high = config["initial_speed"]
    if low > high:
        raise _fail("initial_speed", f"must be a range [low, high] with low <= high, got {config['initial_speed']!r}")
    if high > config["max_speed"]:
        raise _fail("initial_speed", f"exceeds max_speed {config['max_speed']}")
    out["throttle_levels"] = tuple(float(v) for v in config["throttle_levels"])
    if config["simulation_frequency"] % config["policy_frequency"]:
        raise _fail("simulation_frequency", f"must be a multiple of policy_frequency {config['policy_frequency']}")
    if set(config["reward_weights"]) != set(_REWARD_TERMS):
        raise _fail(
            "reward_weights", f"must map exactly {list(_REWARD_TERMS)} to numbers, got {config['reward_weights']!r}"
        )
    return out
