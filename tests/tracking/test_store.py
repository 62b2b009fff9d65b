"""MLflow tracking on a real SQLite store: run states, crashes, signals, concurrent creation."""

from __future__ import annotations

import multiprocessing
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mlflow import MlflowClient

from stlmarl.tracking import flatten_params, prepare_store, start_run, tracking_uri


@pytest.fixture
def uri(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'mlflow.db'}"


def status(uri: str, run_id: str) -> str:
    return MlflowClient(uri).get_run(run_id).info.status


def test_default_store_is_sqlite_in_the_working_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    assert tracking_uri() == f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert tracking_uri() == "http://127.0.0.1:5000"


def test_a_run_logs_params_metrics_artifacts_and_finishes(uri, tmp_path):
    artifact = tmp_path / "config.yaml"
    artifact.write_text("a: 1\n")
    with start_run("scenario_x", "run-a", params={"ppo": {"lr": 0.001}, "seed": 3}, uri=uri) as run:
        with pytest.warns(RuntimeWarning, match="'train/nan' is nan at step 100"):
            run.log_metrics({"train/stl_return": 1.5, "train/nan": float("nan")}, step=100)
        run.log_metrics({"train/stl_return": 2.5, "train/nan": float("inf")}, step=200)  # warned once per name
        assert run.non_finite == {"train/nan": 2}
        run.log_artifact(artifact)
        assert status(uri, run.run_id) == "RUNNING"
    client = MlflowClient(uri)
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED"
    assert got.data.params == {"ppo.lr": "0.001", "seed": "3"}
    history = client.get_metric_history(run.run_id, "train/stl_return")
    assert [(m.step, m.value) for m in history] == [(100, 1.5), (200, 2.5)]
    assert "train/nan" not in got.data.metrics  # non-finite values are not logged, but counted:
    counts = client.get_metric_history(run.run_id, "tracking/non_finite")
    assert [(m.step, m.value) for m in counts] == [(100, 1.0), (200, 2.0)]
    assert [a.path for a in client.list_artifacts(run.run_id)] == ["config.yaml"]
    experiment = client.get_experiment(got.info.experiment_id)
    assert experiment.name == "scenario_x"
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"  # MLflow 3's UI: runs


def test_an_exception_ends_the_run_failed(uri):
    with pytest.raises(RuntimeError, match="boom"), start_run("e", "r", uri=uri) as run:
        raise RuntimeError("boom")
    assert status(uri, run.run_id) == "FAILED"


def test_ctrl_c_ends_the_run_killed(uri):
    with pytest.raises(KeyboardInterrupt), start_run("e", "r", uri=uri) as run:
        raise KeyboardInterrupt
    assert status(uri, run.run_id) == "KILLED"


def _script(uri: str, body: str) -> list[str]:
    code = textwrap.dedent(
        f"""
        import sys, time
        from stlmarl.tracking import start_run
        with start_run("e", "crashing", uri={uri!r}) as run:
            print(run.run_id, flush=True)
        """
    )
    return [sys.executable, "-c", code + textwrap.indent(textwrap.dedent(body), "    ")]


def test_a_crashing_process_leaves_its_run_failed_not_finished(uri):
    result = subprocess.run(_script(uri, "raise SystemExit('crash')"), capture_output=True, text=True, check=False)
    assert result.returncode != 0
    run_id = result.stdout.split()[0]
    assert status(uri, run_id) == "FAILED"


def test_sigterm_ends_the_run_killed(uri):
    process = subprocess.Popen(_script(uri, "time.sleep(60)"), stdout=subprocess.PIPE, text=True)
    try:
        run_id = process.stdout.readline().split()[0]
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert status(uri, run_id) == "KILLED"


def _create(uri: str) -> None:
    prepare_store(uri)
    with start_run("shared", f"r{time.time_ns()}", uri=uri):
        pass


def test_concurrent_first_creation_of_the_store(uri):
    context = multiprocessing.get_context("spawn")
    workers = [context.Process(target=_create, args=(uri,)) for _ in range(4)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=120)
    assert [w.exitcode for w in workers] == [0, 0, 0, 0]
    client = MlflowClient(uri)
    (experiment,) = [e for e in client.search_experiments() if e.name == "shared"]
    assert len(client.search_runs([experiment.experiment_id])) == 4


def test_flatten_params():
    assert flatten_params({"a": {"b": 1, "c": {"d": [1, 2]}}, "e": None}) == {
        "a.b": "1",
        "a.c.d": "[1, 2]",
        "e": "None",
    }
