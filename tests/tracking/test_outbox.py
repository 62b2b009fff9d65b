"""A real MLflow server (platform/start_mlflow_server.sh) stopped by its PID mid-run and started
again on the same store: no metric lost, none twice, in order with their own steps and times;
still away at the end: the outbox file, delivered later by ``python -m stlmarl.tracking.flush``."""

from __future__ import annotations

import subprocess
import sys

import pytest
from mlflow import MlflowClient

from stlmarl.tracking import outbox, start_run
from tests.platform.servers import free_port, mlflow_env, serving


@pytest.fixture
def server(tmp_path, monkeypatch):
    """A function starting the server (a context manager) on one port and store, as often as asked."""
    monkeypatch.setattr(outbox, "RETRY_EVERY_S", 0.0)  # try the store at every log call
    port = free_port()
    env = mlflow_env(port, f"sqlite:///{tmp_path / 'server.db'}", tmp_path / "artifacts")
    starts = iter(range(100))

    def up():
        return serving("start_mlflow_server.sh", env, port, tmp_path / f"server{next(starts)}.log", group_first=True)

    return up, f"http://127.0.0.1:{port}"


@pytest.mark.slow  # about a minute each: the server starts two or three times
def test_metrics_logged_while_the_server_is_away_arrive_once_in_order(server, tmp_path):
    up, uri = server
    with up():
        opened = start_run("outage", "away-and-back", uri=uri)
        run = opened.__enter__()
        run.log_metrics({"m": 1.0}, step=1)
    with pytest.warns(RuntimeWarning, match="MLflow store unreachable"):
        run.log_metrics({"m": 2.0}, step=2)  # no exception: kept
    run.log_metrics({"m": 3.0, "n": 30.0}, step=3)
    kept = {(m.key, m.step): m.timestamp for m in run.outbox.pending}
    assert sorted(kept) == [("m", 2), ("m", 3), ("n", 3)]
    with up():
        run.log_metrics({"m": 4.0}, step=4)
        opened.__exit__(None, None, None)
        client = MlflowClient(uri)
        history = client.get_metric_history(run.run_id, "m")
        assert [(p.step, p.value) for p in history] == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0)]
        assert {(p.key, p.step): p.timestamp for p in history if p.step in (2, 3)} == {
            k: v for k, v in kept.items() if k[0] == "m"
        }  # their own times, not the delivery's
        assert [p.step for p in client.get_metric_history(run.run_id, "n")] == [3]
        assert client.get_run(run.run_id).info.status == "FINISHED"
    assert not run.outbox.path.exists()


@pytest.mark.slow
def test_a_server_still_away_at_the_end_leaves_a_file_that_flush_delivers(server, tmp_path):
    up, uri = server
    artifact = tmp_path / "curve.png"
    artifact.write_bytes(b"png")
    with up():
        opened = start_run("outage", "away-at-the-end", uri=uri)
        run = opened.__enter__()
        run.outbox.directory = tmp_path / "runs"
        run.log_metrics({"m": 1.0}, step=1)
    with pytest.warns(RuntimeWarning, match="MLflow store unreachable"):
        run.log_metrics({"m": 2.0}, step=2)
    run.log_artifact(artifact)
    artifact.unlink()  # a temporary file: the outbox kept a copy
    opened.__exit__(None, None, None)  # the run's end, with the store away
    file = tmp_path / "runs" / f"mlflow_outbox_{run.run_id}.jsonl"
    assert file.exists()
    with up():
        client = MlflowClient(uri)
        assert client.get_run(run.run_id).info.status == "RUNNING"  # MLflow never heard the end
        result = subprocess.run(
            [sys.executable, "-m", "stlmarl.tracking.flush", str(file)],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert result.returncode == 0, result.stderr
        assert "1 metrics, 1 artifacts delivered, ended FINISHED" in result.stdout
        got = client.get_run(run.run_id)
        assert got.info.status == "FINISHED"
        assert got.data.tags["tracking.delivered_late"] == file.name
        assert [p.step for p in client.get_metric_history(run.run_id, "m")] == [1, 2]
        assert [a.path for a in client.list_artifacts(run.run_id)] == ["curve.png"]
    assert not file.exists()
