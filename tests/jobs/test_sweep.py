"""jobs.sweep on the shared local Ray and a real MLflow store: parent and child runs, resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from mlflow import MlflowClient

import jobs.experiment
from jobs.experiment import load_experiment
from jobs.sweep import PARENT, cell_id, sweep
from stlmarl.tracking.reap import orphaned_runs
from tests.platform.servers import assert_loopback_only, group_alive, ray_sockets
from tests.tracking.test_reap import killed_run

from .experiments import tiny_experiment
from .test_cell_identity import with_new_field


@pytest.fixture
def store(tmp_path, monkeypatch) -> str:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)  # reports/ goes here
    return uri


def runs(client: MlflowClient) -> list:
    experiment = client.get_experiment_by_name("simple_coordination2")
    return client.search_runs([experiment.experiment_id])


@pytest.mark.slow
def test_a_sweep_runs_each_cell_once_as_children_of_one_parent(ray_session, store, tmp_path, capsys, monkeypatch):
    path = tiny_experiment(tmp_path, "tiny", checkpoint_every=1)
    experiment = load_experiment(path)
    cells = sweep(experiment, uri=store)
    assert set(cells) == {cell_id(c) for c in experiment.cells()}
    client = MlflowClient(store)
    (parent,) = [r for r in runs(client) if r.data.tags.get("role") == "sweep"]
    children = [r for r in runs(client) if r.data.tags.get(PARENT) == parent.info.run_id]
    assert parent.info.status == "FINISHED"
    assert parent.info.run_name == "tiny"
    assert sorted(r.data.tags["method"] for r in children) == ["mappo", "stl_guided"]
    for child in children:
        tags = child.data.tags
        assert child.info.status == "FINISHED"
        assert (tags["sweep"], tags["seed"], tags["shield"]) == ("tiny", "0", "on")
        assert cells[tags["cell"]] == child.info.run_id
        assert tags["ray_node"]  # where it ran
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "report")} >= {
        "report/table.md",
        "report/intervals.csv",
    }
    assert (tmp_path / "reports" / "tiny" / "table.md").exists()
    kind = client.get_experiment_by_name("simple_coordination2").tags
    assert kind["mlflow.experimentKind"] == "custom_model_development"

    # again: nothing to do
    capsys.readouterr()
    assert sweep(experiment, uri=store) == cells
    assert "2 cells, 2 finished before" in capsys.readouterr().out
    assert len(runs(client)) == 3

    # a later version whose TrainConfig has one more field (at its default): still nothing to do
    with monkeypatch.context() as patch:
        patch.setattr(jobs.experiment, "TrainConfig", with_new_field())
        later = load_experiment(path)
        assert all(hasattr(c, "new_knob") for c in later.cells())
        assert sweep(later, uri=store) == cells
    assert "2 cells, 2 finished before" in capsys.readouterr().out
    assert len(runs(client)) == 3

    # a cell killed mid-training continues in its own run, the other is not touched
    killed = children[0]
    client.set_terminated(killed.info.run_id, status="KILLED")
    before = {r.info.run_id: r.info.end_time for r in children}
    assert sweep(experiment, uri=store) == cells
    after = {r.info.run_id: r for r in runs(client) if r.data.tags.get(PARENT) == parent.info.run_id}
    assert set(after) == set(before)  # no new child run
    assert after[killed.info.run_id].info.status == "FINISHED"
    (untouched,) = [r for r in children if r is not killed]
    assert after[untouched.info.run_id].info.end_time == before[untouched.info.run_id]


@pytest.mark.slow
def test_a_sweep_killed_mid_cell_resumes_without_duplicates(ray_session, store, tmp_path):
    """The sweep's driver (and its local Ray) SIGKILLed once a cell has checkpointed: run again,
    each cell ends FINISHED in a single child run, each env step logged once."""
    path = tiny_experiment(tmp_path, "tiny", checkpoint_every=1, env_steps=1280)
    driver = subprocess.Popen(
        [sys.executable, "-m", "jobs.sweep", str(path)],
        env={**os.environ, "MLFLOW_TRACKING_URI": store, "RAY_ADDRESS": ""},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    while not list((tmp_path / "runs").glob("*/checkpoint_00002")):
        assert driver.poll() is None, "the sweep ended before it could be killed"
        assert time.monotonic() < deadline, "no checkpoint within 300 s"
        time.sleep(0.2)
    assert_loopback_only(ray_sockets(driver.pid, settle=0))  # the sweep's own local Ray
    os.killpg(driver.pid, signal.SIGKILL)  # the driver and the Ray it started: a crash
    driver.wait()
    while group_alive(driver.pid):
        time.sleep(0.2)
    client = MlflowClient(store)
    unfinished = [r for r in runs(client) if r.data.tags.get("cell") and r.info.status != "FINISHED"]
    assert unfinished  # killed mid-cell
    deadline = time.monotonic() + 60  # their driver, a Ray worker, exits once it misses its raylet
    while not {r.info.run_id for r in unfinished} <= {o.run_id for o in orphaned_runs(client)}:
        assert time.monotonic() < deadline, "a killed sweep's cell still has a live driver after 60 s"
        time.sleep(1)
    stray = killed_run(store, load_experiment(path).scenario)  # a killed jobs.train's, in the same experiment

    cells = sweep(load_experiment(path), uri=store)
    assert client.get_run(stray).info.status == "FAILED"  # reaped at the sweep's start
    assert "is gone" in client.get_run(stray).data.tags["reaped"]
    children = [r for r in runs(client) if r.data.tags.get("cell")]
    assert sorted(r.info.run_id for r in children) == sorted(cells.values())  # one run per cell
    assert orphaned_runs(client) == []
    for child in children:
        assert child.info.status == "FINISHED"
        steps = [p.step for p in client.get_metric_history(child.info.run_id, "time/env_steps_per_s")]
        assert sorted(steps) == [256, 512, 768, 1024, 1280], child.data.tags["method"]
