"""platform/start_mlflow_server.sh: a real MLflow server on 127.0.0.1, written to through
stlmarl.tracking exactly as jobs do with MLFLOW_TRACKING_URI set; stopped by its PID."""

from __future__ import annotations

import psutil
import pytest
from mlflow import MlflowClient

from stlmarl.tracking import start_run

from .servers import free_port, mlflow_env, serving


@pytest.fixture
def server(tmp_path):
    port = free_port()
    env = mlflow_env(port, f"sqlite:///{tmp_path / 'server.db'}", tmp_path / "artifacts")
    with serving("start_mlflow_server.sh", env, port, tmp_path / "server.log", group_first=True):
        yield f"http://127.0.0.1:{port}", port, tmp_path


def test_jobs_log_to_the_server(server, monkeypatch):
    uri, port, tmp_path = server
    listening = [c.laddr for c in psutil.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
    assert {a.ip for a in listening if a.port == port} == {"127.0.0.1"}
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    artifact = tmp_path / "config.yaml"
    artifact.write_text("seed: 0\n")
    with start_run("traffic_jam", "via-server", params={"seed": 0}) as run:
        run.log_metrics({"train/stl_return": 3.0}, step=10)
        run.log_artifact(artifact)
    client = MlflowClient(uri)
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED"
    assert got.data.metrics["train/stl_return"] == 3.0
    assert [a.path for a in client.list_artifacts(run.run_id)] == ["config.yaml"]
    assert list((tmp_path / "artifacts").rglob("config.yaml")), "the server stores the artifacts"
