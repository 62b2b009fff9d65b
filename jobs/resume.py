"""Continuing a ``jobs.train`` run that did not finish: :func:`resumable` gives its config (its
``config.yaml`` artifact, :func:`jobs.run_config.read_config`) and where it stopped (its last
checkpoint under ``<output>/<run name>/``, its last logged step), for ``python -m jobs.train
--resume <run id>`` and a sweep run again. Runs whose driver is gone are marked FAILED first
(``python -m jobs.reap``, every sweep's start)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from envs.scenarios import scenario_metrics
from jobs.run_config import CONFIG_ARTIFACT, TrainConfig, read_config
from stlmarl.plots import CURVES
from stlmarl.tracking import prepare_store


@dataclass
class Resume:
    """Where an unfinished run stopped (:func:`resumable`)."""

    run_id: str
    run_name: str
    checkpoint: Path | None  # its last checkpoint; None: start over (in the same run)
    iteration: int  # the checkpoint's iteration (0: none)
    checkpoint_steps: int  # env steps sampled when it was saved
    history: list[tuple[int, dict]] = field(default_factory=list)  # the logged iterations, for the plot

    @property
    def logged_steps(self) -> int:
        """Env steps of its last logged iteration: later ones are logged again, earlier not."""
        return self.history[-1][0] if self.history else 0


def resumable(run_id: str, client=None) -> tuple[TrainConfig, Resume]:
    """The config of the unfinished ``jobs.train`` run ``run_id`` (its ``config.yaml``) and where
    it stopped: its last checkpoint under ``<output>/<run name>/`` (run from the directory it was
    started in) and its last logged step."""
    client = client or prepare_store()
    run = client.get_run(run_id)  # an unknown id raises MLflow's own clear error
    if run.info.status == "FINISHED":
        raise ValueError(f"run {run_id} is FINISHED: nothing to resume")
    with tempfile.TemporaryDirectory() as tmp:
        config = read_config(client.download_artifacts(run_id, CONFIG_ARTIFACT, tmp))
    out_dir = Path(config.output) / run.info.run_name
    checkpoints = sorted(out_dir.glob("checkpoint_[0-9]*"))
    checkpoint = checkpoints[-1] if checkpoints else None
    points: dict[int, dict] = {}
    own = [metric.logged() for metric in scenario_metrics(config.scenario)]
    for key in (*CURVES, *own, "time/env_steps_per_s"):
        for point in client.get_metric_history(run_id, key):
            points.setdefault(point.step, {})[key] = point.value
    iteration = int(checkpoint.name.split("_")[1]) if checkpoint else 0
    logged = sorted(points)  # one point per iteration: the iteration-th is the checkpoint's
    resume = Resume(
        run_id=run_id,
        run_name=run.info.run_name,
        checkpoint=checkpoint,
        iteration=iteration,
        checkpoint_steps=logged[iteration - 1] if 0 < iteration <= len(logged) else 0,
        history=sorted(points.items()),
    )
    return config, resume
