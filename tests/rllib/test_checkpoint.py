"""Checkpoint, restore into a fresh algorithm, and the remote env runners sample with the restored
weights (RLlib alone left a remote runner with its random weights in 7 of 13 restores)."""

from __future__ import annotations

import torch

from stlmarl.rllib import SHARED_POLICY, restore

from .tiny import small_config


def runner_weights(algo) -> list[dict]:
    return algo.env_runner_group.foreach_env_runner(
        lambda runner: runner.module[SHARED_POLICY].get_state(), local_env_runner=False
    )


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        assert torch.equal(torch.as_tensor(value), torch.as_tensor(b[key])), key


def test_restore_then_train_samples_with_the_restored_weights(ray_session, tmp_path):
    config = small_config(env_runners=1, envs_per_runner=1)
    trained = config.build_algo()
    try:
        trained.train()
        trained.save_to_path(str(tmp_path / "checkpoint"))
        saved = trained.learner_group.get_weights()[SHARED_POLICY]
    finally:
        trained.stop()

    fresh = small_config(env_runners=1, envs_per_runner=1, seed=7).build_algo()
    try:
        (before,) = runner_weights(fresh)
        assert any(not torch.equal(torch.as_tensor(before[k]), torch.as_tensor(saved[k])) for k in before)
        restore(fresh, tmp_path / "checkpoint")
        (after,) = runner_weights(fresh)
        assert_same(after, {k: saved[k] for k in after})  # the runner holds the checkpoint's actor
        result = fresh.train()
        assert result["env_runners"]["num_env_steps_sampled"] > 0
    finally:
        fresh.stop()
