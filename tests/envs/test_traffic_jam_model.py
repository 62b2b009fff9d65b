"""The shield's vectorized model against highway-env's own simulation of the same step."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from envs import traffic_jam
from envs.traffic_jam.config import BRAKE, LANE_RIGHT
from envs.traffic_jam.model import TrafficJamModel


def scenes(n_scenes: int, warmup: int, factory=traffic_jam.parallel_env):
    """Parallel envs on highway-env's own simulation, a few random steps into an episode."""
    rng = np.random.default_rng(0)
    out = []
    for seed in range(n_scenes):
        env = factory(backend="highway")  # the reference: highway-env's own objects
        env.reset(seed=seed)
        for _ in range(warmup):
            if not env.agents:
                break
            env.step({a: int(rng.integers(env.action_space(a).n)) for a in env.agents})
        if env.agents and not env.core.crashed.any():
            out.append(env)
    return out


def assert_predicted(env, model, joint, rng_label: str) -> int:
    """Predict every joint action of ``joint`` ``[P, N]`` from ``env``'s scene and step a copy of
    the simulator with each; compare where the step made no new crash, arrival or exit (the
    model does not predict those). Old wrecks and arrived agents are compared too."""
    snap = env.snapshot()
    predicted = model.predict(snap, joint)
    checked = 0
    for p, actions in enumerate(joint):
        sim = copy.deepcopy(env.core)
        sim.step(tuple(int(a) for a in actions))
        if sim.newly_done.any() or (sim.snapshot().crashed != snap.crashed).any():
            continue
        truth, where = sim.snapshot(), f"{rng_label} row {p}"
        # wrecks touching another vehicle get collision pushes, which the model leaves out
        free = ~(snap.crashed & (touching(snap) | touching(truth)))
        np.testing.assert_allclose(predicted.position[p][free], truth.position[free], rtol=0, atol=1e-9, err_msg=where)
        np.testing.assert_allclose(predicted.speed[p][free], truth.speed[free], rtol=0, atol=1e-9, err_msg=where)
        np.testing.assert_allclose(predicted.heading[p][free], truth.heading[free], rtol=0, atol=1e-9, err_msg=where)
        compared = truth.active & free
        np.testing.assert_array_equal(predicted.lane[p][compared], truth.lane[compared], err_msg=where)
        np.testing.assert_allclose(predicted.target_speed[p], truth.target_speed, rtol=0, atol=1e-12, err_msg=where)
        np.testing.assert_array_equal(predicted.target_lane[p], truth.target_lane, err_msg=where)
        checked += 1
    return checked


def touching(snap, gap: float = 1.0) -> np.ndarray:
    """[V] bool: the vehicle's rotated box comes within ``gap`` metres of another active one's."""
    c, s_ = np.abs(np.cos(snap.heading)), np.abs(np.sin(snap.heading))
    hx = snap.length / 2 * c + snap.width / 2 * s_
    hy = snap.length / 2 * s_ + snap.width / 2 * c
    dx = np.abs(snap.position[:, None, 0] - snap.position[None, :, 0]) - hx[:, None] - hx[None, :]
    dy = np.abs(snap.position[:, None, 1] - snap.position[None, :, 1]) - hy[:, None] - hy[None, :]
    near = (np.maximum(dx, 0) ** 2 + np.maximum(dy, 0) ** 2 < gap**2) & snap.active[None, :]
    np.fill_diagonal(near, False)
    return near.any(axis=1)


def joint_actions(model, rng, rows: int = 12) -> np.ndarray:
    joint = rng.integers(0, model.n_actions, size=(rows, model.n_agents))
    joint[0] = BRAKE
    joint[1] = LANE_RIGHT  # also lane changes refused as unreachable, after queued ones
    return joint


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_prediction_equals_the_simulator(factory):
    rng = np.random.default_rng(1)
    checked = 0
    for env in scenes(12, 4, factory):
        checked += assert_predicted(
            env, TrafficJamModel(env.core.config), joint_actions(TrafficJamModel(env.core.config), rng), "early"
        )
    assert checked >= 20


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_prediction_after_long_brake_heavy_warmups_with_wrecks_and_arrivals(factory):
    """Scenes deep into episodes: many brakes (standstills, the stop hold), lane changes queued
    across lanes, agents at the blockage, wrecks braking to a stop."""
    rng = np.random.default_rng(2)
    checked, seen = 0, {"wreck": 0, "standing": 0, "at_blockage": 0}
    for seed in range(10):
        env = factory(backend="highway")
        env.reset(seed=seed)
        model = TrafficJamModel(env.core.config)
        weights = np.ones(model.n_actions)
        weights[[BRAKE, LANE_RIGHT, model.n_actions - 1]] = [4.0, 3.0, 3.0]
        for step in range(120):
            if not env.agents:
                break
            env.step({a: int(rng.choice(model.n_actions, p=weights / weights.sum())) for a in env.agents})
            if step % 15 == 14 and env.agents:
                snap, n = env.snapshot(), model.n_agents
                seen["wreck"] += int(snap.crashed[:n].any())
                seen["standing"] += int(((snap.speed[:n] == 0) & snap.active[:n]).any())
                seen["at_blockage"] += int((abs(snap.position[:n, 0] - env.core.p_road[0]) < 20).any())
                checked += assert_predicted(env, model, joint_actions(model, rng), f"seed {seed} step {step}")
    assert checked >= 60
    assert all(count >= 1 for count in seen.values()), seen


def test_prediction_of_placed_scenes_at_the_blockage():
    """Hand-placed: braking to a standstill right before a broken-down car (the stop hold), an
    agent arriving at its destination (then off the road), one merging into the open lane
    beside the blockage."""
    env = traffic_jam.parallel_env(backend="highway")
    env.reset(seed=0)
    model = TrafficJamModel(env.core.config)
    core = env.core
    core.place_agent(0, 192.0, 2, 1.0, target_speed=0.0)  # lane 2 blocked at 200 m
    core.place_agent(1, 294.0, 3, 12.0)  # destination (300, 12): arrives in the first step
    core.place_agent(2, 170.0, 2, 8.0)
    checked = 0
    for step in range(8):
        checked += assert_predicted(env, model, joint_actions(model, np.random.default_rng(step)), f"placed {step}")
        plan = {"agent_0": BRAKE, "agent_1": 4 + 3, "agent_2": LANE_RIGHT}
        env.step({a: plan[a] for a in env.agents})
    assert checked >= 40
    assert env.snapshot().speed[0] == 0.0  # it did stand still
    assert env.core.arrived[1]
    assert not env.snapshot().active[1]


def test_constant_control_override_matches_the_simulator():
    env = scenes(10, 3)[0]
    model = TrafficJamModel(env.core.config)
    snap = env.snapshot()
    controls = np.array([[[-2.0, 0.05], [1.0, -0.02], [np.nan, np.nan]]])
    actions = np.zeros((1, 3), dtype=int)
    predicted = model.predict(snap, actions, controls)
    sim = copy.deepcopy(env.core)
    sim.control_overrides = {0: tuple(controls[0, 0]), 1: tuple(controls[0, 1])}
    sim.step((0, 0, 0))
    assert sim.control_overrides == {}  # for one step only
    np.testing.assert_allclose(predicted.position[0], sim.snapshot().position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(predicted.speed[0], sim.snapshot().speed, rtol=0, atol=1e-9)


def test_nominal_controls_are_the_first_frame_controls():
    env = scenes(10, 3)[0]
    model = TrafficJamModel(env.core.config)
    actions = np.array([[BRAKE, 4, 1]])
    u = model.nominal_controls(env.snapshot(), actions)
    sim = copy.deepcopy(env.core)
    sim.action_type.act(tuple(actions[0]))  # sets targets and computes the first frame's controls
    for i, vehicle in enumerate(sim.controlled_vehicles):
        assert u[0, i, 0] == pytest.approx(vehicle.action["acceleration"], abs=1e-12)
        assert u[0, i, 1] == pytest.approx(vehicle.action["steering"], abs=1e-12)


def test_per_scene_joint_actions_predict_each_scene_under_its_own():
    """``predict(stacked, actions [E, P, N])`` (the shield's cut-in check: each env its own rows)
    is each scene predicted alone under its own rows; one scene cannot take per-scene rows."""
    envs = scenes(12, warmup=2)
    model = TrafficJamModel(envs[0].core.config)
    rng = np.random.default_rng(3)
    snaps = [env.snapshot() for env in envs]
    joints = np.stack([joint_actions(model, rng, rows=5) for _ in snaps])
    assert len(snaps) >= 3
    assert not all(np.array_equal(joints[0], j) for j in joints[1:])  # rows differ between scenes
    together = model.predict(model.stack(snaps), joints)
    for e, (snap, joint) in enumerate(zip(snaps, joints, strict=True)):
        alone = model.predict(snap, joint)
        for name in set(model.STACKED) - {"wait"}:
            np.testing.assert_array_equal(getattr(together, name)[e], getattr(alone, name), err_msg=name)
    with pytest.raises(ValueError, match="per-scene actions"):
        model.predict(snaps[0], joints)


def test_a_rollout_is_predict_and_select_step_after_step():
    """``rollout(stacked, BRAKE, k)`` (the shield's look ahead, k steps per compiled call) gives
    what k one-step predictions, each from the last one's scene, give."""
    envs = scenes(12, warmup=2)
    model = TrafficJamModel(envs[0].core.config)
    rng = np.random.default_rng(5)
    start = model.stack([env.snapshot() for env in envs])
    moved = model.predict(start, joint_actions(model, rng, rows=len(envs))[:, None, :])  # lane changes under way
    start = model.select(moved, (np.arange(len(envs)), np.zeros(len(envs), dtype=int)))
    assert model.maneuvering(start).any()
    path = model.rollout(start, BRAKE, 4)
    scene_now, brake = start, np.full((1, model.n_agents), BRAKE)
    for t in range(4):
        step = model.predict(scene_now, brake)
        scene_now = model.select(step, (np.arange(len(envs)), np.zeros(len(envs), dtype=int)))
        for name in set(model.STACKED) - {"wait"}:
            np.testing.assert_array_equal(getattr(path, name)[:, t], getattr(scene_now, name), err_msg=f"{name} {t}")
    np.testing.assert_array_equal(model.select(path, (np.arange(len(envs)), np.full(len(envs), 3))).wait, start.wait)
