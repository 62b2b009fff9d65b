"""Runs whose driver is gone are found by their driver tags and marked FAILED (by
``python -m jobs.reap``); runs whose driver lives are left alone."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from mlflow import MlflowClient

from stlmarl.tracking import start_run
from stlmarl.tracking.reap import driver_tags, orphaned_runs, reap

KILLED_DRIVER = """
import os, signal, sys
from stlmarl.tracking import start_run
with start_run(sys.argv[1], "killed") as run:
    run.log_metrics({"m": 1.0}, step=1)
    print(run.run_id, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def killed_run(store: str, experiment: str = "reaping") -> str:
    """A run of ``experiment`` whose driver was SIGKILLed mid-run (MLflow leaves it RUNNING)."""
    done = subprocess.run(
        [sys.executable, "-c", KILLED_DRIVER, experiment],
        env={**os.environ, "MLFLOW_TRACKING_URI": store},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == -signal.SIGKILL, done.stderr
    return done.stdout.split()[0]


def test_jobs_reap_marks_a_killed_drivers_run_failed_and_leaves_a_live_one(tmp_path, monkeypatch):
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    dead = killed_run(store)
    client = MlflowClient(store)
    assert client.get_run(dead).info.status == "RUNNING"
    with start_run("reaping", "alive") as live:  # this process: its driver lives
        reaped = subprocess.run(
            [sys.executable, "-m", "jobs.reap"],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert reaped.returncode == 0, reaped.stderr
        assert f"marked FAILED: run {dead} (reaping/killed): driver process" in reaped.stdout
        assert f"python -m jobs.train --resume {dead}" in reaped.stdout
        assert "1 run(s) marked FAILED" in reaped.stdout
        assert client.get_run(live.run_id).info.status == "RUNNING"
    after = client.get_run(dead)
    assert after.info.status == "FAILED"
    assert "is gone" in after.data.tags["reaped"]
    assert after.info.end_time is not None
    assert client.get_run(live.run_id).info.status == "FINISHED"


def test_a_reused_pid_is_not_the_driver(tmp_path):
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(store)
    with start_run("reaping", "pid-reused", uri=store) as run:
        assert orphaned_runs(client) == []
        # the same PID, started at another time: another process
        client.set_tag(run.run_id, "driver.started", str(float(driver_tags()["driver.started"]) - 100))
        (orphan,) = orphaned_runs(client)
        assert orphan.run_id == run.run_id
        assert orphaned_runs(client, ["another experiment"]) == []


def test_a_run_of_another_host_is_orphaned_only_once_silent(tmp_path):
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(store)
    with start_run("reaping", "elsewhere", uri=store) as run:
        client.set_tag(run.run_id, "driver.host", f"not-{socket.gethostname()}")
        run.log_metrics({"m": 1.0}, step=1)
        assert reap(client, stale_after_s=3600) == []  # it logged a moment ago
        time.sleep(1.1)
        (orphan,) = reap(client, stale_after_s=1.0)
        assert "silent" in orphan.reason
        assert f"on not-{socket.gethostname()}" in orphan.reason
        assert client.get_run(run.run_id).info.status == "FAILED"
