"""The training loop (stlmarl.rllib.loop) on a stand-in algorithm whose ``train()`` reports a
chosen lifetime env-step count: where it stops, what it counts, when it gives up."""

from __future__ import annotations

import pytest
from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

from stlmarl.rllib import results
from stlmarl.rllib.loop import training_iterations
from stlmarl.rllib.results import SamplingStalledError


class CountingAlgo:
    """``train()`` adds ``per_iteration`` env steps to the lifetime count (None: reports none)."""

    def __init__(self, per_iteration: int | None, start: int = 0):
        self.per_iteration, self.lifetime, self.calls = per_iteration, start, 0

    def train(self) -> dict:
        self.calls += 1
        if self.per_iteration is None:
            return {ENV_RUNNER_RESULTS: {}}
        self.lifetime += self.per_iteration
        return {ENV_RUNNER_RESULTS: {NUM_ENV_STEPS_SAMPLED_LIFETIME: self.lifetime, "episode_return_mean": -1.5}}


def test_it_trains_until_the_budget_and_counts_each_iterations_steps():
    algo = CountingAlgo(300)
    its = list(training_iterations(algo, env_steps=1000))
    assert [it.env_steps for it in its] == [300, 600, 900, 1200]  # the iteration that crosses it is the last
    assert [it.new_env_steps for it in its] == [300] * 4
    assert [it.number for it in its] == [1, 2, 3, 4]
    assert its[-1].metrics["train/return"] == -1.5
    assert its[-1].metrics["time/env_steps_per_s"] == pytest.approx(300 / its[-1].seconds)


def test_a_resumed_loop_counts_from_the_checkpoint():
    algo = CountingAlgo(300, start=600)
    its = list(training_iterations(algo, env_steps=1000, start_steps=600, start_iteration=2))
    assert [(it.number, it.env_steps, it.new_env_steps) for it in its] == [(3, 900, 300), (4, 1200, 300)]
    assert list(training_iterations(CountingAlgo(300), env_steps=600, start_steps=600)) == []  # already done


def test_iterations_bound_the_loop_and_no_bound_runs_on():
    algo = CountingAlgo(10)
    assert len(list(training_iterations(algo, env_steps=10_000, iterations=3))) == 3
    endless = training_iterations(algo)
    assert [next(endless).env_steps for _ in range(5)] == [40, 50, 60, 70, 80]


def test_a_loop_that_samples_nothing_stops_with_the_stall_error(monkeypatch):
    monkeypatch.setattr(results, "STALL_TIMEOUT_S", 0.0)
    algo = CountingAlgo(None)
    with pytest.raises(SamplingStalledError, match="no env step sampled"):
        list(training_iterations(algo, env_steps=100))
    assert algo.calls == 1
