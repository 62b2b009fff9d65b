"""Traffic-jam on highway-env: API conformance, hand-built scenes, determinism, rendering."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs import traffic_jam
from envs.specs import spec_path
from envs.traffic_jam import ConfigError, scene
from envs.traffic_jam.config import BRAKE, KEEP
from stlmarl.stl import load_spec
from stlmarl.stl.reward import window_reward

SPEC = load_spec(spec_path(traffic_jam.SPEC))


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_pettingzoo_parallel_api(factory):
    parallel_api_test(factory(), num_cycles=200)


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_pettingzoo_seed_determinism(factory):
    parallel_seed_test(factory, num_cycles=50)


def run_episode(env, seed: int, policy_seed: int):
    rng = np.random.default_rng(policy_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    while env.agents:
        actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
        obs, rewards, *_ = env.step(actions)
        trace.append((obs, rewards))
    return trace


def test_identical_seeds_give_identical_episodes_and_different_seeds_differ():
    a, b = traffic_jam.parallel_env(), traffic_jam.parallel_env()
    first, second = run_episode(a, 7, 1), run_episode(b, 7, 1)
    assert len(first) == len(second)
    for x, y in zip(first, second, strict=True):
        np.testing.assert_equal(x, y)
    a.reset(seed=7)
    start_7 = a.snapshot().position.copy()
    a.reset(seed=8)
    assert not np.array_equal(start_7, a.snapshot().position)


def test_gymnasium_registry_and_highway_env_convention():
    env = gym.make("traffic-jam-v0").unwrapped
    obs, info = env.reset(seed=0)
    assert len(obs) == 3
    assert env.observation_space.contains(obs)
    obs, reward, _terminated, _truncated, info = env.step((KEEP, KEEP, KEEP))
    assert len(info["agents_rewards"]) == 3
    assert reward == pytest.approx(sum(info["agents_rewards"]))
    assert len(gym.make("traffic-jam-expansion-v0").unwrapped.controlled_vehicles) == 6


def test_spaces_signals_and_state():
    env = traffic_jam.parallel_env()
    obs, infos = env.reset(seed=3)
    for agent in env.possible_agents:
        assert env.observation_space(agent).contains(obs[agent])
        assert env.observation_space(agent).shape == (scene.observation_size(3, 3),)
        assert env.action_space(agent).n == 4 + len(traffic_jam.DEFAULTS["throttle_levels"])
        assert set(infos[agent]["stl_signals"]) == set(SPEC.signals)
    assert env.state_space.contains(env.state())
    # the STL reward runs on the env's own signals
    signals = scene.stl_signals(env.snapshot())
    assert window_reward(SPEC, {k: v[:, None] for k, v in signals.items()}).shape == (3,)


# ----------------------------------------------------------------------------- hand-built scenes


def hand_scene() -> scene.Snapshot:
    """3 agents and 2 broken-down cars; lanes 0..3 at y = 0, 4, 8, 12; p_road = (200, 12)."""
    x = [150.0, 185.0, 170.0, 200.0, 200.0]
    lane = [3, 3, 2, 2, 1]
    return scene.Snapshot(
        position=np.array([[xi, 4.0 * li] for xi, li in zip(x, lane, strict=True)]),
        speed=np.array([10.0, 4.0, 6.0, 0.0, 0.0]),
        heading=np.zeros(5),
        acceleration=np.zeros(5),
        lane=np.array(lane),
        length=np.full(5, 5.0),
        width=np.full(5, 2.0),
        is_agent=np.array([True, True, True, False, False]),
        active=np.array([True, True, True, True, True]),
        crashed=np.zeros(5, dtype=bool),
        target_speed=np.array([10.0, 4.0, 6.0, 0.0, 0.0]),
        target_lane=np.array(lane),
        destination=np.tile([300.0, 12.0], (3, 1)),
        wait=np.array([0, 3, 0]),
        p_road=np.array([200.0, 12.0]),
        lanes_count=4,
        lane_width=4.0,
    )


def test_stl_signals_on_a_hand_built_scene():
    sig = scene.stl_signals(hand_scene())
    inf = np.inf
    # agent 0 (x150, lane 3): front agent 1 at 185 -> 35 - 5 = 30; left lane 2: agent 2 at 170,
    # lateral gap 4 - 2 = 2, longitudinal 20 - 5 = 15 -> hypot(15, 2); no lane 4 on the right.
    # The broken-down cars count in an agent's own lane only (agent 2's front): in a neighbouring
    # lane they are nobody's leader (they never move over), so agents 1 and 2 have none on the left
    np.testing.assert_allclose(sig["dist_front"], [30.0, inf, 25.0])
    np.testing.assert_allclose(sig["speed_front"], [4.0, 0.0, 0.0])
    np.testing.assert_allclose(sig["dist_left_front"], [np.hypot(15.0, 2.0), inf, inf])
    np.testing.assert_allclose(sig["speed_left_front"], [6.0, 0.0, 0.0])
    np.testing.assert_allclose(sig["dist_right_front"], [inf, inf, np.hypot(10.0, 2.0)])
    np.testing.assert_allclose(sig["speed_right_front"], [0.0, 0.0, 4.0])
    np.testing.assert_allclose(sig["dist_dest"], [150.0, 115.0, np.hypot(130.0, 4.0)])
    np.testing.assert_allclose(sig["dist_road"], [50.0, 15.0, np.hypot(30.0, 4.0)])
    np.testing.assert_allclose(sig["wait"], [0.0, 3.0, 0.0])
    np.testing.assert_allclose(sig["speed"], [10.0, 4.0, 6.0])
    # an inactive (arrived) agent is nobody's leader
    gone = hand_scene().replace(active=np.array([True, False, True, True, True]))
    assert scene.stl_signals(gone)["dist_front"][0] == inf


def test_safety_formula_on_the_hand_built_scene():
    rho = SPEC["safe_distance"].formula.robustness({k: v[:, None] for k, v in scene.stl_signals(hand_scene()).items()})
    # agent 2 (6 m/s): the stopped car 25 m ahead -> 25 - 6**2/10 - 1; agent 1 ahead in lane 3
    # (4 m/s) -> hypot(10, 2) - (6**2 - 4**2)/10 - 1; the broken-down car in lane 1 does not count
    assert rho[2] == pytest.approx(min(25 - 3.6 - 1, np.hypot(10, 2) - 2.0 - 1))
    # agent 0: agent 1 30 m ahead (4 m/s), agent 2 on its left (6 m/s)
    assert rho[0] == pytest.approx(min(30 - (10**2 - 4**2) / 10 - 1, np.hypot(15, 2) - (10**2 - 6**2) / 10 - 1))


def place(env, i: int, x: float, lane: int, speed: float, *, target_speed: float | None = None) -> None:
    """Move agent ``i`` of a parallel env to (x, lane) with the given speed (a test scene)."""
    env.core.place_agent(i, x, lane, speed, target_speed=target_speed)


def test_a_forced_collision_marks_exactly_the_agents_involved():
    env = traffic_jam.parallel_env()
    env.reset(seed=0)
    place(env, 0, 100.0, 3, 15.0)  # fast, right behind agent 1
    place(env, 1, 108.0, 3, 0.0)
    place(env, 2, 40.0, 0, 5.0)
    crashed_step = None
    for step in range(10):
        _, _, terminations, _, infos = env.step(dict.fromkeys(env.agents, KEEP))
        if terminations.get("agent_0"):
            crashed_step = step
            break
    assert crashed_step is not None
    assert infos["agent_0"]["crashed"]
    assert infos["agent_1"]["crashed"]
    assert not infos["agent_2"]["crashed"]
    assert terminations == {"agent_0": True, "agent_1": True, "agent_2": False}
    assert all(info["collision"] for info in infos.values())
    assert env.agents == ["agent_2"]


def test_a_crash_into_a_broken_down_vehicle():
    env = traffic_jam.parallel_env()
    env.reset(seed=1)
    place(env, 0, 185.0, 1, 12.0)  # lane 1 is blocked at x = 200
    place(env, 1, 60.0, 3, 5.0)
    place(env, 2, 60.0, 0, 5.0)
    for _ in range(15):
        _, _, terminations, _, infos = env.step(dict.fromkeys(env.agents, KEEP))
        if terminations.get("agent_0"):
            break
    assert infos["agent_0"]["crashed"]
    assert not (infos["agent_1"]["crashed"])
    assert not (infos["agent_2"]["crashed"])


def test_arrival_terminates_only_that_agent_and_it_leaves_the_road():
    env = traffic_jam.parallel_env()
    env.reset(seed=2)
    dest_x = env.core.destinations[0, 0]
    place(env, 0, dest_x - 6.0, 3, 10.0)
    place(env, 1, 100.0, 3, 5.0)
    place(env, 2, 100.0, 0, 5.0)
    _, rewards, terminations, truncations, infos = env.step(dict.fromkeys(env.agents, KEEP))
    assert terminations == {"agent_0": True, "agent_1": False, "agent_2": False}
    assert infos["agent_0"]["arrived"]
    assert not infos["agent_0"]["crashed"]
    assert env.agents == ["agent_1", "agent_2"]
    assert not env.snapshot().active[0]
    assert not any(truncations.values())
    _, rewards, _, _, _ = env.step(dict.fromkeys(env.agents, KEEP))
    assert set(rewards) == {"agent_1", "agent_2"}


def test_wait_counter_counts_standing_before_the_narrow_road_and_stops_after_it():
    env = traffic_jam.parallel_env()
    env.reset(seed=3)
    place(env, 0, 185.0, 3, 0.0, target_speed=0.0)  # stands 15 m before p_road
    place(env, 1, 60.0, 0, 5.0)
    place(env, 2, 60.0, 1, 5.0)
    for expected in (1, 2, 3, 4):
        _, _, _, _, infos = env.step({"agent_0": BRAKE, "agent_1": KEEP, "agent_2": KEEP})
        assert infos["agent_0"]["wait"] == expected
    throttle = 4 + len(traffic_jam.DEFAULTS["throttle_levels"]) - 1  # the strongest speed-up
    for _ in range(30):  # drive through the narrow road
        _, _, _, _, infos = env.step({"agent_0": throttle, "agent_1": BRAKE, "agent_2": BRAKE})
    waited = infos["agent_0"]["wait"]
    assert env.snapshot().position[0, 0] > env.core.p_road[0]
    for _ in range(5):  # past p_road, standing still no longer counts
        _, _, _, _, infos = env.step({"agent_0": BRAKE, "agent_1": BRAKE, "agent_2": BRAKE})
    assert infos["agent_0"]["wait"] == waited
    assert 4 <= waited < 10


def test_truncation_at_the_step_limit():
    env = traffic_jam.parallel_env(duration=5)
    env.reset(seed=0)
    for _ in range(4):
        env.step(dict.fromkeys(env.agents, BRAKE))
    _, _, terminations, truncations, _ = env.step(dict.fromkeys(env.agents, BRAKE))
    assert all(truncations.values())
    assert not any(terminations.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_bad_actions_are_rejected_by_name():
    env = traffic_jam.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"agent_9"):
        env.step({"agent_9": 0})


def test_baseline_reward_terms():
    env = traffic_jam.parallel_env(reward_weights={"speed": 1.0, "collision": 0.0, "destination": 0.0})
    env.reset(seed=0)
    _, rewards, *_ = env.step(dict.fromkeys(env.agents, KEEP))
    speeds = env.snapshot().speed[:3] / traffic_jam.DEFAULTS["max_speed"]
    np.testing.assert_allclose([rewards[a] for a in env.possible_agents], speeds)


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"n_agents": 0}, "n_agents"),
        ({"n_agents": 9}, "n_agents"),
        ({"n_agents": 2.5}, "n_agents"),
        ({"open_lane": 4}, "open_lane"),
        ({"open_lane": -1}, "open_lane"),
        ({"blocked_lanes": [0, 3]}, "blocked_lanes"),
        ({"blocked_lanes": [7]}, "blocked_lanes"),
        ({"lanes_count": 1}, "lanes_count"),
        ({"throttle_levels": ["fast"]}, "throttle_levels"),
        ({"initial_speed": (12.0, 8.0)}, "initial_speed"),
        ({"duration": 0}, "duration"),
        ({"simulation_frequency": 16}, "simulation_frequency"),
        ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
        ({"max_speed": float("nan")}, "max_speed"),
        ({"start_rows": 12}, "start_rows"),
        ({"agents": 3}, "unknown key"),
    ],
)
def test_bad_config_names_the_key(config, key):
    with pytest.raises(ConfigError, match=key):
        traffic_jam.parallel_env(**config)


# ----------------------------------------------------------------------------- rendering


def test_render_gives_non_blank_frames_and_the_camera_follows_the_agents():
    env = traffic_jam.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3
    assert frame.shape[2] == 3
    assert frame.dtype == np.uint8
    assert frame.std() > 10
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5
    viewer = env.core.viewer
    np.testing.assert_allclose(viewer.window_position(), env.snapshot().position[:3].mean(axis=0))
    place(env, 0, 10.0, 0, 0.0)
    env.core.done[0] = True  # agent 0 out of the picture: the camera centres on the others
    np.testing.assert_allclose(viewer.window_position(), env.snapshot().position[1:3].mean(axis=0))
    env.close()


RENDER_ONE_FRAME = """
from envs import traffic_jam
env = traffic_jam.parallel_env(render_mode="rgb_array")
env.reset(seed=0)
print(float(env.render().std()))
"""


def test_rendering_without_a_runtime_dir_says_nothing_and_still_draws():
    """SDL's "XDG_RUNTIME_DIR is invalid or not set" (a session without one: containers, Ray
    workers) is not printed during a GIF, and the frame is drawn (not SDL's dummy driver)."""
    env = {k: v for k, v in os.environ.items() if k not in {"XDG_RUNTIME_DIR", "SDL_VIDEODRIVER"}}
    result = subprocess.run(
        [sys.executable, "-c", RENDER_ONE_FRAME], env=env, capture_output=True, text=True, timeout=300, check=True
    )
    assert "XDG_RUNTIME_DIR" not in result.stdout + result.stderr
    assert float(result.stdout.split()[-1]) > 10  # not a black frame


def test_a_random_policy_collides_in_a_noticeable_fraction_of_episodes():
    env = traffic_jam.parallel_env()
    collided = sum(any(info["collision"] for info in run_info(env, seed)) for seed in range(10))
    assert collided >= 3, f"only {collided}/10 random episodes had a collision"


def run_info(env, seed: int):
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    infos = {}
    while env.agents:
        _, _, _, _, infos = env.step({a: int(rng.integers(env.action_space(a).n)) for a in env.agents})
    return infos.values()


def scene_of(x, lane, speed, target_lane=None, n_agents=None) -> scene.Snapshot:
    """Vehicles on a 4-lane road, heading straight; the last ones are obstacles."""
    v = len(x)
    n = v if n_agents is None else n_agents
    lane = np.array(lane)
    return scene.Snapshot(
        position=np.array([[xi, 4.0 * li] for xi, li in zip(x, lane, strict=True)], dtype=float),
        speed=np.array(speed, dtype=float),
        heading=np.zeros(v),
        acceleration=np.zeros(v),
        lane=lane,
        length=np.full(v, 5.0),
        width=np.full(v, 2.0),
        is_agent=np.arange(v) < n,
        active=np.ones(v, dtype=bool),
        crashed=np.zeros(v, dtype=bool),
        target_speed=np.array(speed, dtype=float),
        target_lane=lane if target_lane is None else np.array(target_lane),
        destination=np.tile([300.0, 12.0], (n, 1)),
        wait=np.zeros(n, dtype=int),
        p_road=np.array([200.0, 12.0]),
        lanes_count=4,
        lane_width=4.0,
    )


def test_a_vehicle_beside_the_ego_counts_and_one_entirely_behind_does_not():
    # agent 1 is beside agent 0 (centre 2 m behind, front edge past agent 0's rear edge)
    sig = scene.stl_signals(scene_of([100.0, 98.0], [3, 2], [10.0, 10.0]))
    assert sig["dist_left_front"][0] == pytest.approx(2.0)  # the lateral gap between the boxes
    sig = scene.stl_signals(scene_of([100.0, 94.0], [3, 2], [10.0, 10.0]))  # 6 m behind: clear
    assert sig["dist_left_front"][0] == np.inf


def test_a_broken_down_car_leads_in_the_own_lane_only_and_from_a_lane_change_command_on():
    # agent 0 in lane 3 passes a broken-down car in lane 2 (10 m ahead): not its left leader, so
    # phi_i1 does not cap the pass at a crawl; once agent 0 commands a change into lane 2, the
    # car is in its own lane span and is its front leader at once (the shield then refuses it)
    passing = scene_of([100.0, 110.0], [3, 2], [10.0, 0.0], n_agents=1)
    sig = scene.stl_signals(passing)
    assert sig["dist_left_front"][0] == np.inf
    assert sig["dist_front"][0] == np.inf
    turning = scene.stl_signals(scene_of([100.0, 110.0], [3, 2], [10.0, 0.0], target_lane=[2, 2], n_agents=1))
    assert turning["dist_front"][0] == pytest.approx(np.hypot(5.0, 2.0))
    # an agent there (it may move over) still counts as the left leader
    agent = scene.stl_signals(scene_of([100.0, 110.0], [3, 2], [10.0, 0.0], n_agents=2))
    assert agent["dist_left_front"][0] == pytest.approx(np.hypot(5.0, 2.0))


def test_a_commanded_lane_change_counts_in_the_target_lane_at_once():
    # agent 1 in lane 1 heading for lane 2 is in agent 0's left lane (2) before it arrives there
    snap = scene_of([100.0, 120.0], [3, 1], [10.0, 10.0], target_lane=[3, 2])
    sig = scene.stl_signals(snap)
    assert sig["dist_left_front"][0] == pytest.approx(np.hypot(15.0, 6.0))
    assert scene.stl_signals(scene_of([100.0, 120.0], [3, 1], [10.0, 10.0]))["dist_left_front"][0] == np.inf


def test_the_leader_is_the_vehicle_that_binds_the_safe_distance():
    # lane 2: agent 1 10 m ahead at the ego's speed; a stopped car 45 m ahead. At 20 m/s the
    # stopped car binds (45 - 400/10 = 5 < 10); at 10 m/s the moving one does (10 < 45 - 10)
    fast = scene.stl_signals(scene_of([150.0, 165.0, 200.0], [2, 2, 2], [20.0, 20.0, 0.0], n_agents=2))
    assert (fast["dist_front"][0], fast["speed_front"][0]) == (pytest.approx(45.0), 0.0)
    slow = scene.stl_signals(scene_of([150.0, 165.0, 200.0], [2, 2, 2], [10.0, 10.0, 0.0], n_agents=2))
    assert (slow["dist_front"][0], slow["speed_front"][0]) == (pytest.approx(10.0), 10.0)


def test_signals_of_batched_scenes_equal_the_scenes_one_by_one():
    rng = np.random.default_rng(0)
    snaps = [
        scene_of(list(rng.uniform(100, 200, 5)), list(rng.integers(0, 4, 5)), list(rng.uniform(0, 15, 5)), n_agents=3)
        for _ in range(4)
    ]
    batched = snaps[0].replace(
        position=np.stack([s.position for s in snaps]),
        speed=np.stack([s.speed for s in snaps]),
        heading=np.stack([s.heading for s in snaps]),
        lane=np.stack([s.lane for s in snaps]),
        target_lane=np.stack([s.target_lane for s in snaps]),
        active=np.stack([s.active for s in snaps]),
    )
    together = scene.stl_signals(batched)
    for b, snap in enumerate(snaps):
        for name, value in scene.stl_signals(snap).items():
            np.testing.assert_allclose(together[name][b], value, err_msg=name)


def test_blocked_gap_is_the_room_to_the_broken_down_car_in_the_target_lane():
    snap = scene_of([180.0, 150.0, 170.0, 200.0], [2, 3, 2, 2], [5.0, 5.0, 5.0, 0.0], n_agents=3)
    # agent 0: front 182.5, the car's rear 197.5; agent 1 in the open lane; agent 2 is behind
    # agent 0 but its gap counts the broken-down car only (agents are phi_i1's business)
    np.testing.assert_allclose(scene.blocked_gap(snap), [15.0, np.inf, 25.0])
    turning = scene_of(
        [180.0, 150.0, 170.0, 200.0], [2, 3, 2, 2], [5.0] * 3 + [0.0], target_lane=[3, 3, 2, 2], n_agents=3
    )
    assert scene.blocked_gap(turning)[0] == np.inf  # committed to the open lane
    passed = scene_of([210.0, 150.0, 170.0, 200.0], [2, 3, 2, 2], [5.0] * 3 + [0.0], n_agents=3)
    assert scene.blocked_gap(passed)[0] == np.inf  # it is behind
    touching = scene_of([196.0, 150.0, 170.0, 200.0, 230.0], [2, 3, 2, 2, 2], [5.0] * 3 + [0.0] * 2, n_agents=3)
    np.testing.assert_allclose(scene.blocked_gap(touching), [0.0, np.inf, 25.0])  # overlap: 0; the nearer binds
    assert scene.stl_signals(snap)["dist_blocked"][0] == 15.0
