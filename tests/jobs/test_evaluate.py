"""jobs.evaluate's door: what it refuses before loading a checkpoint (a real one: test_train.py)."""

from __future__ import annotations

import pytest

from jobs import evaluate as evaluate_job
from stlmarl.tracking import tracking_uri


def fake_checkpoint(path):
    """A folder laid out as an algorithm checkpoint (nothing in it is ever loaded here)."""
    (path / "learner_group" / "learner" / "rl_module").mkdir(parents=True)
    return path


def refused(capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as exit_:
        evaluate_job.main(list(args))
    assert exit_.value.code == 2
    return capsys.readouterr().err


def test_a_folder_that_is_not_a_checkpoint_is_refused(tmp_path, capsys):
    err = refused(capsys, "--checkpoint", str(tmp_path), "--scenario", "traffic_jam", "--trust-checkpoint")
    assert "is not an algorithm checkpoint" in err
    assert "learner_group/learner/rl_module" in err


def test_a_checkpoint_from_outside_the_runs_and_the_store_needs_trust(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path / "..")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    outside = fake_checkpoint(tmp_path / "downloaded")
    err = refused(capsys, "--checkpoint", str(outside), "--scenario", "traffic_jam")
    assert "a checkpoint is a pickle" in err
    assert "--trust-checkpoint" in err
    assert str(tmp_path / "store" / "mlartifacts") in err  # where it may come from


def test_the_runs_folder_and_the_store_artifacts_are_trusted(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    roots = evaluate_job.trusted_roots(tracking_uri())
    assert roots == [tmp_path / "runs", tmp_path / "store" / "mlartifacts"]
    for inside in (tmp_path / "runs" / "r" / "checkpoint_final", tmp_path / "store" / "mlartifacts" / "1" / "c"):
        evaluate_job.check_checkpoint(None, fake_checkpoint(inside), trust=False)  # no error: no parser call
