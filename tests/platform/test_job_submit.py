"""A real Ray head from platform/start_ray_head.sh, a real `ray job submit`, a real MLflow store.

The head runs as a subprocess with its own ports and token file, and is stopped by its PID
(never `ray stop`, which would kill every Ray process on the machine).
"""

from __future__ import annotations

import time

import pytest
from mlflow import MlflowClient

from .servers import head_env, is_loopback, listening_sockets, ray_cli, ray_status, serving, submit


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("head")
    env = head_env(tmp, num_cpus=2)
    with serving("start_ray_head.sh", env, int(env["RAY_DASHBOARD_PORT"]), tmp / "head.log") as process:
        env["HEAD_SESSION"] = str(process.pid)  # the script's session: every process of the head
        yield env, tmp


def test_every_socket_of_the_head_listens_on_loopback_only(head):
    env, _ = head
    ports = {int(env[k]) for k in ("RAY_HEAD_PORT", "RAY_DASHBOARD_PORT", "RAY_CLIENT_SERVER_PORT")}
    ports.add(int(env["RAY_DASHBOARD_AGENT_LISTEN_PORT"]))  # the job agent: the last to come up
    deadline = time.monotonic() + 60
    while not ports <= {port for _, _, port in listening_sockets(int(env["HEAD_SESSION"]))}:
        assert time.monotonic() < deadline, listening_sockets(int(env["HEAD_SESSION"]))
        time.sleep(1)
    time.sleep(3)  # the agents' own servers (metrics, runtime env) follow within a second
    sockets = listening_sockets(int(env["HEAD_SESSION"]))
    names = {name for name, _, _ in sockets}
    assert {"gcs_server", "raylet"} <= names, sockets
    assert len(sockets) >= 8, sockets  # GCS, raylet (2), dashboard, its metrics, agent (3), client server
    exposed = [s for s in sockets if not is_loopback(s[1])]
    assert not exposed, f"listening beyond loopback: {exposed}"


def test_the_gcs_wants_the_token(head):
    env, tmp = head
    wrong = tmp / "wrong_token_gcs"
    wrong.write_text("1" * 64)
    status = ray_status(env, RAY_AUTH_TOKEN_PATH=str(wrong))
    assert status.returncode != 0
    good = ray_status(env)
    assert good.returncode == 0, good.stdout + good.stderr


@pytest.mark.slow  # 65-100 s: the job's driver, its env runner and evaluation (the rest of the file: 15 s)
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
