"""A store that fails mid-run and recovers: no metric lost, none twice, in order with their own
steps and times; still away at the end: the outbox file, delivered later by
``python -m stlmarl.tracking.flush``. First on a real SQLite store behind a client that fails on
command (fast), then against a real MLflow server (platform/start_mlflow_server.sh) stopped by
its PID and started again on the same store (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from mlflow import MlflowClient

from stlmarl.tracking import outbox, start_run
from stlmarl.tracking.flush import deliver_file
from tests.platform.servers import free_port, mlflow_env, serving


class FlakyClient:
    """A real ``MlflowClient`` whose writes fail while :attr:`down` (as a store that went away)."""

    WRITES = frozenset({"log_batch", "log_artifact", "log_artifacts", "set_terminated"})

    def __init__(self, client: MlflowClient):
        self.client, self.down, self.refused = client, False, 0

    def __getattr__(self, name):
        method = getattr(self.client, name)
        if name not in self.WRITES:
            return method

        def call(*args, **kwargs):
            if self.down:
                self.refused += 1
                raise ConnectionError("store away")
            return method(*args, **kwargs)

        return call


@pytest.fixture
def flaky(tmp_path, monkeypatch):
    """A run on a real SQLite store whose client fails on command; the outbox keeps at most 3
    metrics in memory (the rest in its file) and tries the store at every log call."""
    monkeypatch.setattr(outbox, "RETRY_EVERY_S", 0.0)
    monkeypatch.setattr(outbox, "MEMORY_LIMIT", 3)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    opened = start_run("outage", "flaky", uri=uri)
    run = opened.__enter__()
    run.outbox.directory = tmp_path / "runs"
    client = FlakyClient(run.outbox.client)
    run.outbox.client = client
    return opened, run, client, MlflowClient(uri)


def test_metrics_logged_while_the_store_fails_arrive_once_in_order_with_their_own_times(flaky):
    opened, run, client, store = flaky
    run.log_metrics({"m": 1.0}, step=1)
    client.down = True
    with pytest.warns(RuntimeWarning, match="MLflow store unreachable"):
        run.log_metrics({"m": 2.0}, step=2)  # no exception: kept
    for step in (3, 4, 5):
        run.log_metrics({"m": float(step), "n": 10.0 * step}, step=step)
    assert client.refused >= 4  # tried at each call, and failed
    assert run.outbox.path.exists()  # past MEMORY_LIMIT: the rest went to the file
    kept = {(m.key, m.step): m.timestamp for m in run.outbox.pending}
    in_file = [json.loads(line)["metric"] for line in run.outbox.path.read_text().splitlines()[1:]]
    kept |= {(key, step): timestamp for key, _, timestamp, step in in_file}
    assert len(kept) == 7  # m at 2-5, n at 3-5
    time.sleep(0.05)  # a delivery that stamped its own time would differ
    client.down = False
    run.log_metrics({"m": 6.0}, step=6)
    opened.__exit__(None, None, None)
    history = store.get_metric_history(run.run_id, "m")
    assert [(p.step, p.value) for p in history] == [(s, float(s)) for s in range(1, 7)]
    delivered = {(p.key, p.step): p.timestamp for p in [*history, *store.get_metric_history(run.run_id, "n")]}
    assert {k: delivered[k] for k in kept} == kept  # their own times, not the delivery's
    assert [p.step for p in store.get_metric_history(run.run_id, "n")] == [3, 4, 5]
    assert store.get_run(run.run_id).info.status == "FINISHED"
    assert not run.outbox.path.exists()


def test_a_store_still_failing_at_the_end_leaves_a_file_that_delivers_everything(flaky, monkeypatch):
    opened, run, client, store = flaky
    monkeypatch.setitem(outbox.Outbox.close.__kwdefaults__, "pause_s", 0.0)  # its retries at once
    run.log_metrics({"m": 1.0}, step=1)
    client.down = True
    with pytest.warns(RuntimeWarning, match="MLflow store unreachable"):
        run.log_metrics({"m": 2.0}, step=2)
    for step in (3, 4, 5):
        run.log_metrics({"m": float(step)}, step=step)
    opened.__exit__(None, None, None)
    assert store.get_run(run.run_id).info.status == "RUNNING"  # the end did not arrive either
    sent = deliver_file(run.outbox.path)
    assert sent == {"run_id": run.run_id, "metrics": 4, "artifacts": 0, "end": "FINISHED"}
    assert [p.step for p in store.get_metric_history(run.run_id, "m")] == [1, 2, 3, 4, 5]
    assert store.get_run(run.run_id).info.status == "FINISHED"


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
        run.outbox.directory = tmp_path / "runs"  # a failing test leaves its file there, not in the repository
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
