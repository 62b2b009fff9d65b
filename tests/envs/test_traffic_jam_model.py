"""The shield's vectorized model against highway-env's own simulation of the same step."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from envs import traffic_jam
from envs.traffic_jam.config import BRAKE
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


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_prediction_equals_the_simulator(factory):
    rng = np.random.default_rng(1)
    checked = 0
    for env in scenes(12, 4, factory):
        model = TrafficJamModel(env.core.config)
        snap = env.snapshot()
        joint = rng.integers(0, model.n_actions, size=(12, model.n_agents))
        joint[0] = BRAKE
        predicted = model.predict(snap, joint)
        for p, actions in enumerate(joint):
            sim = copy.deepcopy(env.core)
            sim.step(tuple(int(a) for a in actions))
            if sim.crashed.any() or sim.done.any():
                continue  # collisions and arrivals are not modelled
            truth = sim.snapshot()
            np.testing.assert_allclose(predicted.position[p], truth.position, rtol=0, atol=1e-9)
            np.testing.assert_allclose(predicted.speed[p], truth.speed, rtol=0, atol=1e-9)
            np.testing.assert_allclose(predicted.heading[p], truth.heading, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(predicted.lane[p], truth.lane)
            np.testing.assert_allclose(predicted.target_speed[p], truth.target_speed, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(predicted.target_lane[p], truth.target_lane)
            checked += 1
    assert checked >= 20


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
