"""Traffic-jam on highway-env: the paper's CARLA scenario rebuilt on highway-env's road network,
kinematic bicycle vehicles, controllers and renderer (registered as ``traffic-jam-v0``).

Broken-down vehicles stand still across every lane but ``open_lane`` at ``blockage_position``;
``n_agents`` controlled vehicles start behind them in random (seeded) start slots and must pass
through the open lane to their destinations beyond it, keeping a safe distance and not waiting
too long in front of the narrow road ``p_road`` (the open lane at the blockage).

The scene is stepped either by highway-env's own ``Road`` and vehicles (``backend="highway"``,
the reference) or by the compiled twin of :mod:`.engine` (``backend="compiled"``, the default):
then the vehicle objects are placed at reset, as for highway-env, and afterwards only written for
drawing. Multi-agent from the first line: per-agent rewards, ``crashed``, arrival and termination; an
agent that arrives leaves the road, one that crashes stays on it as a wreck; the episode ends
when every agent is done or after ``duration`` steps. The gym API follows highway-env's
multi-agent convention (tuple actions and observations, ``info["agents_rewards"]`` and
``info["agents_terminated"]``); :mod:`envs.traffic_jam.parallel` is the PettingZoo face.

Actions per agent (Discrete(4 + l)): 0 keep lane and target speed, 1 change to the left lane,
2 change to the right lane, 3 brake (full braking to a standstill), 4.. ``throttle_levels``: target speed
changed by that many m/s. They set the targets of highway-env's ``ControlledVehicle``
controllers (a speed P-controller bounded by ``accel_limit``/``brake_limit``, the lateral
position/heading cascade); observations: :func:`envs.traffic_jam.scene.observations`.
"""

from __future__ import annotations

import functools
import os
import tempfile
from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import ActionType
from highway_env.envs.common.graphics import EnvViewer
from highway_env.envs.common.observation import ObservationType
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import Obstacle

from . import scene, scene_kernels
from .config import BRAKE, DEFAULTS, LANE_LEFT, LANE_RIGHT, STOP_HOLD_SPEED, road_length, validate
from .engine import CompiledScene

AGENT_COLOR, CRASHED_COLOR = (50, 120, 255), (255, 140, 0)


class BrokenDownVehicle(Obstacle):
    """A car-sized obstacle (highway-env draws obstacles yellow, red once hit)."""

    LENGTH = 5.0
    WIDTH = 2.0


class AgentVehicle(ControlledVehicle):
    """highway-env's ``ControlledVehicle`` with bounded acceleration and a stop hold.

    The discrete action only changes the controllers' targets (lane, speed); the controllers
    then compute steering and acceleration at every simulation frame, as in highway-env.
    """

    def __init__(self, road, position, heading: float = 0, speed: float = 0, *, limits: dict[str, Any]):
        super().__init__(road, position, heading, speed, target_speed=speed)
        self.accel_limit = float(limits["accel_limit"])
        self.brake_limit = float(limits["brake_limit"])
        self.max_speed = float(limits["max_speed"])
        self.throttle_levels = tuple(limits["throttle_levels"])
        #: (acceleration, steering) applied instead of the controllers' output for one env step
        #: (a CBF-QP correction of the shield); None: the controllers drive
        self.control_override: tuple[float, float] | None = None

    @property
    def color(self) -> tuple[int, int, int]:
        """Blue (the paper's autonomous vehicles); orange once crashed. Read by highway-env's renderer."""
        return CRASHED_COLOR if self.crashed else AGENT_COLOR

    def speed_control(self, target_speed: float) -> float:
        """highway-env's speed P-controller, bounded; a target of 0 means braking at
        ``brake_limit`` to a standstill (a P-controller would brake ever softer near 0 m/s, and
        the safe-distance rule counts on full braking)."""
        if target_speed <= 0.0:
            return -self.brake_limit if self.speed > 0.0 else 0.0
        return float(np.clip(super().speed_control(target_speed), -self.brake_limit, self.accel_limit))

    def apply(self, action: int, control: tuple[float, float] | None = None) -> None:
        """Set the controllers' targets for one discrete action (see the module docstring);
        ``control`` overrides the controllers' output during this step."""
        self.control_override = control
        meta = None
        if action == LANE_LEFT:
            meta = "LANE_LEFT"
        elif action == LANE_RIGHT:
            meta = "LANE_RIGHT"
        elif action == BRAKE:
            self.target_speed = 0.0
        elif action > BRAKE:
            delta = self.throttle_levels[action - BRAKE - 1]
            self.target_speed = float(np.clip(self.speed + delta, 0.0, self.max_speed))
        self.act(meta)

    def act(self, action=None) -> None:
        super().act(action)
        if self.control_override is not None:
            acceleration, steering = self.control_override
            self.action = {"acceleration": float(acceleration), "steering": float(steering)}

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.target_speed <= 0.0 and self.speed < STOP_HOLD_SPEED:
            self.speed = 0.0


class TrafficJamAction(ActionType):
    """One Discrete(4 + l) action per agent; finished agents' actions are ignored."""

    def __init__(self, env: TrafficJamEnv, **kwargs) -> None:
        super().__init__(env)
        self.n_actions = 4 + len(env.config["throttle_levels"])

    def space(self) -> spaces.Tuple:
        return spaces.Tuple([spaces.Discrete(self.n_actions) for _ in range(self.env.config["n_agents"])])

    @property
    def vehicle_class(self):
        keys = ("accel_limit", "brake_limit", "max_speed", "throttle_levels")
        return functools.partial(AgentVehicle, limits={k: self.env.config[k] for k in keys})

    def act(self, action) -> None:
        overrides = self.env.control_overrides
        for i, vehicle in enumerate(self.env.controlled_vehicles):
            if not self.env.done[i] and not vehicle.crashed:
                vehicle.apply(int(action[i]), overrides.get(i))


class TrafficJamObservation(ObservationType):
    """Per-agent float vectors computed with numpy from the scene snapshot (no pandas)."""

    def space(self) -> spaces.Tuple:
        cfg = self.env.config
        size = scene.observation_size(cfg["n_agents"], cfg["obstacles_observed"])
        box = spaces.Box(-scene.OBS_BOUND, scene.OBS_BOUND, (size,), dtype=np.float32)
        return spaces.Tuple([box for _ in range(cfg["n_agents"])])

    def observe(self) -> tuple[np.ndarray, ...]:
        return tuple(scene.observations(self.env.snapshot(), self.env.config["obstacles_observed"]))


def ensure_runtime_dir() -> None:
    """Give SDL a private ``XDG_RUNTIME_DIR`` (mode 0700) where the session has none or a missing
    one (containers, Ray workers): ``pygame.display.init`` in highway-env's viewer otherwise prints
    "XDG_RUNTIME_DIR is invalid or not set". The video driver is left as it is (never
    ``SDL_VIDEODRIVER=dummy``: the viewer then draws black frames)."""
    current = os.environ.get("XDG_RUNTIME_DIR")
    if not current or not os.path.isdir(current):
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="stlmarl-xdg-")


class AgentsViewer(EnvViewer):
    """highway-env's viewer with the camera on the centre of the agents still on the road."""

    def __init__(self, env: AbstractEnv, config: dict | None = None) -> None:
        ensure_runtime_dir()
        super().__init__(env, config)

    def window_position(self) -> np.ndarray:
        active = [v.position for i, v in enumerate(self.env.controlled_vehicles) if not self.env.done[i]]
        if not active:
            return self.env.p_road.copy()
        return np.mean(active, axis=0)


class TrafficJamEnv(AbstractEnv):
    """The Traffic-jam scenario (see the module docstring)."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(DEFAULTS)
        return config

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self.done = np.zeros(0, dtype=bool)
        #: agent index -> (acceleration, steering) replacing its controllers for the next step only
        self.control_overrides: dict[int, tuple[float, float]] = {}
        self._snapshot: scene.Snapshot | None = None
        self._derived: dict = {}
        #: the compiled backend's scene (None with ``backend="highway"``)
        self.engine: CompiledScene | None = None
        super().__init__(config, render_mode)

    def configure(self, config: dict | None) -> None:
        merged = validate({**self.config, **(config or {})}, set(self.default_config()))
        super().configure(merged)

    def define_spaces(self) -> None:
        self.observation_type = TrafficJamObservation(self)
        self.action_type = TrafficJamAction(self)
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # ------------------------------------------------------------------ scene construction
    @property
    def n_agents(self) -> int:
        return self.config["n_agents"]

    def _reset(self) -> None:
        cfg = self.config
        self.p_road = np.array([cfg["blockage_position"], cfg["open_lane"] * StraightLane.DEFAULT_WIDTH])
        self.destinations = np.tile(self.p_road + np.array([cfg["destination_offset"], 0.0]), (self.n_agents, 1))
        self.road_end = road_length(cfg)
        self._make_road()
        self._make_vehicles()
        n = self.n_agents
        self.step_count = 0
        self.wait = np.zeros(n, dtype=np.int64)
        self.done = np.zeros(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.crashed = np.zeros(n, dtype=bool)
        self.newly_crashed = np.zeros(n, dtype=bool)
        self.newly_done = np.zeros(n, dtype=bool)
        self.collision = False
        self._snapshot = None
        self.engine = None
        if cfg["backend"] == "compiled":
            self.engine = CompiledScene(self.controlled_vehicles, self.road.objects, cfg, StraightLane.DEFAULT_WIDTH)

    def _make_road(self) -> None:
        cfg = self.config
        network = RoadNetwork.straight_road_network(
            cfg["lanes_count"], length=self.road_end, speed_limit=cfg["max_speed"]
        )
        self.road = Road(network=network, np_random=self.np_random, record_history=cfg["show_trajectories"])
        for lane_id in cfg["blocked_lanes"]:
            lane = network.get_lane(("0", "1", lane_id))
            self.road.objects.append(BrokenDownVehicle(self.road, lane.position(cfg["blockage_position"], 0.0)))

    def _make_vehicles(self) -> None:
        """Agents in distinct random start slots (rows behind the blockage x lanes), all at one
        random speed, as a queue of traffic moves (and so that no start breaks a safe distance)."""
        cfg = self.config
        slots = cfg["start_rows"] * cfg["lanes_count"]
        chosen = self.np_random.choice(slots, size=self.n_agents, replace=False)
        speed = self.np_random.uniform(*cfg["initial_speed"])
        self.controlled_vehicles = []
        for slot in chosen:
            row, lane_id = divmod(int(slot), cfg["lanes_count"])
            lane = self.road.network.get_lane(("0", "1", lane_id))
            x = cfg["blockage_position"] - cfg["start_distance"] - row * cfg["row_spacing"]
            x += self.np_random.uniform(-cfg["start_jitter"], cfg["start_jitter"])
            vehicle = self.action_type.vehicle_class(self.road, lane.position(x, 0.0), lane.heading_at(x), speed)
            self.controlled_vehicles.append(vehicle)
            self.road.vehicles.append(vehicle)

    # ------------------------------------------------------------------ dynamics and bookkeeping
    def _simulate(self, action=None) -> None:
        if self.engine is None:
            super()._simulate(action)
        else:  # what AbstractEnv._simulate does, on arrays
            deciding = ~self.done & ~self.engine.crashed[: self.n_agents]
            self.engine.step(action, self.control_overrides, deciding)
            self.steps += self.engine.params.frames
            self.enable_auto_render = False
        self.control_overrides = {}
        self.step_count += 1
        self._snapshot = None
        self._update_agents()

    def _update_agents(self) -> None:
        """Crashes, arrivals, the wait counter (:func:`.scene_kernels.update_agents`); arrived agents
        leave the road."""
        n, cfg, engine = self.n_agents, self.config, self.engine
        if engine is None:
            snap = self.snapshot()
            scene_now = (snap.position, snap.speed, snap.crashed, snap.active)
        else:  # the arrays themselves (no snapshot needed)
            scene_now = (engine.position, engine.speed, engine.crashed, engine.on_road)
        self.newly_crashed, self.newly_done, leaving = scene_kernels.update_agents(
            *scene_now, self.destinations, self.p_road, self.done, self.crashed, self.arrived, self.wait,
            cfg["arrival_radius"], self.road_end, cfg["wait_zone"], cfg["wait_speed"],
        )  # fmt: skip
        self.collision = self.collision or bool(self.newly_crashed.any())
        if engine is not None:
            engine.on_road[:n] &= ~leaving
            self._snapshot = None
            return
        for i in np.flatnonzero(leaving):
            self.road.vehicles.remove(self.controlled_vehicles[i])
        active = snap.active.copy()
        active[:n] &= ~leaving
        self._snapshot, self._derived = snap.replace(active=active, wait=self.wait.copy()), {}

    def place_agent(self, i: int, x: float, lane: int, speed: float, *, target_speed: float | None = None) -> None:
        """Put agent ``i`` at ``x`` [m] on the centre line of ``lane``, along the road, at
        ``speed`` [m/s] with the controllers' targets that lane and ``target_speed`` (default:
        ``speed``). For building test and scripted scenes between steps; both backends."""
        vehicle = self.controlled_vehicles[i]
        road_lane = self.road.network.get_lane(("0", "1", lane))
        vehicle.position = road_lane.position(x, 0.0)
        vehicle.heading = road_lane.heading_at(x)
        vehicle.speed = speed
        vehicle.target_speed = speed if target_speed is None else target_speed
        vehicle.target_lane_index = ("0", "1", lane)
        vehicle.on_state_update()
        if self.engine is not None:
            self.engine.load(i, vehicle)
        self._snapshot = None

    def snapshot(self) -> scene.Snapshot:
        """The scene now, as numpy arrays (cached until the next step)."""
        if self._snapshot is None:
            self._snapshot = self._take_snapshot()
            self._derived = {}
        return self._snapshot

    def _of_snapshot(self, name: str, compute):
        """A value derived from the current snapshot, computed once per snapshot."""
        snap = self.snapshot()
        if name not in self._derived:
            self._derived[name] = compute(snap)
        return self._derived[name]

    def signals(self) -> dict[str, np.ndarray]:
        """Every STL signal of the scene now, ``[N]`` each (:func:`scene.stl_signals`)."""
        return self._of_snapshot("signals", scene.stl_signals)

    def _take_snapshot(self) -> scene.Snapshot:
        if self.engine is not None:
            return self._snapshot_of_arrays(self.engine)
        agents, obstacles = self.controlled_vehicles, self.road.objects
        everything = [*agents, *obstacles]
        on_road = set(map(id, self.road.vehicles))
        return scene.Snapshot(
            position=np.array([v.position for v in everything], dtype=np.float64),
            speed=np.array([v.speed for v in everything], dtype=np.float64),
            heading=np.array([v.heading for v in everything], dtype=np.float64),
            acceleration=np.array([v.action["acceleration"] for v in agents] + [0.0] * len(obstacles)),
            lane=np.array([v.lane_index[2] for v in everything], dtype=np.int64),
            length=np.array([v.LENGTH for v in everything], dtype=np.float64),
            width=np.array([v.WIDTH for v in everything], dtype=np.float64),
            is_agent=np.arange(len(everything)) < len(agents),
            active=np.array([id(v) in on_road for v in agents] + [True] * len(obstacles)),
            crashed=np.array([v.crashed for v in everything]),
            target_speed=np.array([v.target_speed for v in agents] + [0.0] * len(obstacles)),
            target_lane=np.array([v.target_lane_index[2] for v in agents] + [v.lane_index[2] for v in obstacles]),
            **self._snapshot_context(),
        )

    def _snapshot_context(self) -> dict:
        """The Snapshot fields that come from the episode, not from the vehicles (both backends)."""
        return {
            "destination": self.destinations,
            "wait": self.wait.copy(),
            "p_road": self.p_road,
            "lanes_count": self.config["lanes_count"],
            "lane_width": StraightLane.DEFAULT_WIDTH,
            "step": self.step_count,
            "duration": self.config["duration"],
            "brake_limit": self.config["brake_limit"],
        }

    def _snapshot_of_arrays(self, engine: CompiledScene) -> scene.Snapshot:
        is_agent = engine.is_agent
        return scene.Snapshot(
            position=engine.position.copy(),
            speed=engine.speed.copy(),
            heading=engine.heading.copy(),
            acceleration=np.where(is_agent, engine.acceleration, 0.0),
            lane=engine.lane.copy(),
            length=engine.length,
            width=engine.width,
            is_agent=is_agent,
            active=engine.on_road.copy(),
            crashed=engine.crashed.copy(),
            target_speed=engine.target_speed.copy(),
            target_lane=engine.target_lane.copy(),
            **self._snapshot_context(),
        )

    # ------------------------------------------------------------------ rewards, ends, info
    def _rewards(self, action=None) -> dict[str, np.ndarray]:
        """The paper's baseline reward terms per agent (before weighting), [N] each."""
        snap = self.snapshot()
        n = self.n_agents
        dist = self.signals()["dist_dest"]  # |p - p_dest|
        return {
            "speed": np.abs(snap.speed[:n]) / self.config["max_speed"],
            "collision": -self.newly_crashed.astype(np.float64),  # -I_col: 1 on the step of the crash
            "destination": -dist + self.config["destination_constant"],
        }

    def agent_rewards(self) -> np.ndarray:
        """[N]: w1 |v|/v_max + w2 (-I_col) + w3 (-|p - p_dest| + c); 0 for agents done before."""
        return self._of_snapshot("rewards", self._weighted_rewards).copy()

    def _weighted_rewards(self, snap: scene.Snapshot) -> np.ndarray:
        weights = self.config["reward_weights"]
        total = sum(weights[name] * term for name, term in self._rewards().items())
        live = ~self.done | self.newly_done
        return np.where(live, total, 0.0)

    def _reward(self, action) -> float:
        return float(self.agent_rewards().sum())

    def _is_terminated(self) -> bool:
        return bool(self.done.all())

    def _is_truncated(self) -> bool:
        return self.step_count >= self.config["duration"]

    def _info(self, obs, action=None) -> dict:
        signals = self.signals()
        return {
            "agents_rewards": tuple(self.agent_rewards().tolist()),  # Python floats, bools and ints
            "agents_terminated": tuple(self.done.tolist()),
            "crashed": tuple(self.crashed.tolist()),
            "arrived": tuple(self.arrived.tolist()),
            "collision": self.collision,
            "wait": tuple(self.wait.tolist()),
            "stl_signals": signals,
        }

    def state(self) -> np.ndarray:
        """The global state for a centralized critic (:func:`scene.global_state`)."""
        return scene.global_state(self.snapshot())

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.engine is not None:  # highway-env draws its vehicle objects: bring them up to date
            self.engine.sync(self.controlled_vehicles, self.road.objects, self.road)
        if self.viewer is None and self.render_mode is not None:
            self.viewer = AgentsViewer(self)
        return super().render()
