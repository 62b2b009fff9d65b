"""RLlib's fault tolerance as the platform configures it: an env runner whose env throws is
restarted and the training goes on, the restart counted; an env failing on every reset stops the
training with an error, soon (no endless restarts)."""

from __future__ import annotations

import time

import pytest

from callbacks.stl import stl_callbacks
from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env, results
from stlmarl.rllib.loop import training_iterations
from stlmarl.rllib.results import SamplingStalledError

from .faulty import faulty_env
from .tiny import AGENTS, SCENARIO

ENV = "traffic_jam_faulty"


def faulty_config(**env_config):
    register_scenario_env(ENV, faulty_env)
    return mappo_config(
        env=ENV,
        env_config=env_config,
        agents=AGENTS,
        callbacks=stl_callbacks(SCENARIO.spec_path),
        shield_spec=SCENARIO.spec_path,
        env_runners=1,
        envs_per_runner=1,
        settings=PPOSettings(train_batch_size=128, minibatch_size=128, num_epochs=1),
    )


def test_a_runner_whose_env_throws_is_restarted_and_training_goes_on(ray_session, tmp_path):
    marker = tmp_path / "fail_once"
    algo = faulty_config(fail_once=str(marker)).build_algo()
    try:
        marker.touch()  # the runner's next step throws, once
        metrics = [it.metrics for it in training_iterations(algo, env_steps=512)]
        assert not marker.exists()  # the failure happened
        assert metrics[-1]["train/env_runner_restarts"] == 1
        assert metrics[-1]["train/env_runners_healthy"] == 1
    finally:
        algo.stop()


def train_a_while(config, iterations: int = 20) -> int:
    """Train (as jobs.train does); returns the iterations done."""
    algo = config.build_algo()
    try:
        return sum(1 for _ in training_iterations(algo, iterations=iterations))
    finally:
        algo.stop()


def test_an_env_failing_on_every_reset_stops_the_training_soon(ray_session, monkeypatch):
    monkeypatch.setattr(results, "STALL_TIMEOUT_S", 10.0)
    start = time.monotonic()
    with pytest.raises(SamplingStalledError, match=r"no env step sampled for 1\d s"):
        train_a_while(faulty_config(fail_on_reset=True), iterations=100)
    assert time.monotonic() - start < 120


def test_a_healthy_env_is_not_stopped(ray_session):
    assert train_a_while(faulty_config(), iterations=4) == 4
