"""Same seed, same config, same machine, no remote env runners: two trainings log identical
per-iteration metrics (all but the wall-clock ``time/...``), checkpoints included."""

from __future__ import annotations

import pytest
from mlflow import MlflowClient

from jobs.run_config import TrainConfig
from jobs.train import train


def metric_histories(client: MlflowClient, run_id: str) -> dict[str, list[tuple[int, float]]]:
    keys = client.get_run(run_id).data.metrics
    return {
        key: sorted((p.step, p.value) for p in client.get_metric_history(run_id, key))
        for key in keys
        if not key.startswith("time/")
    }


@pytest.mark.slow  # about a minute on a busy machine: two trainings and their evaluations
def test_two_trainings_without_remote_runners_log_the_same_metrics(ray_session, tmp_path, monkeypatch):
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    runs = []
    for attempt in range(2):
        config = TrainConfig(
            seed=3,
            env_steps=768,
            env_runners=0,  # the driver samples: no scheduling order between runners
            envs_per_runner=2,
            eval_episodes=1,  # loads the checkpoint of a training with a local env runner
            checkpoint_every=1,
            output=str(tmp_path / f"runs{attempt}"),
            ppo={"train_batch_size": 256},
        )
        runs.append(train(config))
    client = MlflowClient(store)
    first, second = (metric_histories(client, run_id) for run_id in runs)
    assert len(first["train/stl_return"]) >= 2  # episodes ended in more than one iteration
    assert [step for step, _ in first["train/stl_return"]][-1] == 768
    assert "eval/safety_rate" in first
    assert first == second
