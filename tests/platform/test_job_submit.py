"""A real Ray head from platform/start_ray_head.sh, a real `ray job submit`, a real MLflow store.

The head runs as a subprocess with its own ports and token file, and is stopped by its PID
(never `ray stop`, which would kill every Ray process on the machine).
"""

from __future__ import annotations

import psutil
import pytest
from mlflow import MlflowClient

from .servers import head_env, ray_cli, ray_status, serving, submit


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("head")
    env = head_env(tmp, num_cpus=2)
    with serving("start_ray_head.sh", env, int(env["RAY_DASHBOARD_PORT"]), tmp / "head.log"):
        yield env, tmp


def test_the_dashboard_binds_to_localhost_and_the_gcs_wants_the_token(head):
    env, tmp = head
    port = int(env["RAY_DASHBOARD_PORT"])
    listening = [c.laddr for c in psutil.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
    ours = [addr for addr in listening if addr.port == port]
    assert ours
    assert all(addr.ip == "127.0.0.1" for addr in ours), ours
    # Ray 2.61's GCS gRPC server has no bind-address option (it listens on every interface);
    # the head advertises 127.0.0.1 and token auth guards every call.
    wrong = tmp / "wrong_token_gcs"
    wrong.write_text("1" * 64)
    status = ray_status(env, RAY_AUTH_TOKEN_PATH=str(wrong))
    assert status.returncode != 0
    good = ray_status(env)
    assert good.returncode == 0, good.stdout + good.stderr


def test_a_submitted_training_job_succeeds_and_is_tracked(head):
    env, tmp = head
    db = tmp / "mlflow.db"
    runtime_env = f'{{"env_vars": {{"MLFLOW_TRACKING_URI": "sqlite:///{db}"}}}}'
    submitted = submit(
        env,
        "--submission-id",
        "stlmarl-test-train",
        "--working-dir",
        ".",
        "--runtime-env-json",
        runtime_env,
        "--",
        "python",
        "-m",
        "jobs.train",
        "--env-steps",
        "256",
        "--train-batch-size",
        "256",
        "--env-runners",
        "1",
        "--envs-per-runner",
        "1",
        "--eval-episodes",
        "1",
        "--output",
        str(tmp / "runs"),
    )
    status = ray_cli(env, "status", "stlmarl-test-train")
    assert "job 'stlmarl-test-train' succeeded" in (status.stdout + status.stderr).lower(), (
        submitted.stdout[-3000:] + submitted.stderr[-3000:]
    )
    client = MlflowClient(f"sqlite:///{db}")
    (experiment,) = [e for e in client.search_experiments() if e.name == "traffic_jam"]
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED"
    for key in (
        "train/stl_return",
        "train/stl_return/agent_0",
        "train/safety_rate",
        "train/collisions",
        "train/shield/interventions",
        "eval/stl_return",
        "eval/safety_rate",
    ):
        assert key in run.data.metrics, key
    assert run.data.params["reward"] == "stl"
    assert run.data.params["shield"] == "True"
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "checkpoint", "eval"} <= artifacts
    assert run.info.run_id in submitted.stdout  # the job printed its run id


def test_a_submission_without_the_token_is_refused(head):
    env, tmp = head
    wrong = tmp / "wrong_token"
    wrong.write_text("0" * 32)
    refused = ray_cli({**env, "RAY_AUTH_TOKEN_PATH": str(wrong)}, "submit", "--no-wait", "--", "echo", "hi")
    assert refused.returncode != 0
    assert "token" in (refused.stdout + refused.stderr).lower()
    listed = ray_cli({**env, "RAY_AUTH_TOKEN_PATH": str(tmp / "missing")}, "list")
    assert listed.returncode != 0
