"""Experiment tracking with MLflow's own client (no RLlib here).

- Store: ``MLFLOW_TRACKING_URI`` if set, else the embedded ``sqlite:///mlflow.db`` in the working
  directory (:func:`tracking_uri`), created once, under a file lock, before any worker starts
  (:func:`prepare_store`; concurrent first creation of an SQLite store races).
- One experiment per scenario (tagged :data:`EXPERIMENT_TAGS` for MLflow 3's UI); one run per
  training (:func:`start_run`) with the resolved config as params, metrics with ``step`` = env
  steps sampled, artifacts (config, checkpoint, video).
- A store that stops answering mid-run loses no metric: :mod:`.outbox` keeps them in order and
  delivers them when it is back, or leaves a file for ``python -m stlmarl.tracking.flush``.
- What regenerates a run (git commit, dirty tree, package versions) as tags: :mod:`.provenance`.
- The UI's pages of a sweep (its runs, their compare view): :mod:`.dashboard`.
- Runs whose driver died without a word (SIGKILL, a lost node) found by their driver tags and
  marked FAILED: :mod:`.reap` (``python -m jobs.reap``, every sweep's start).
- A run ends FINISHED only when its block ends normally: an exception ends it FAILED, Ctrl-C or
  SIGTERM (``ray job stop``) KILLED; never left RUNNING, never marked FINISHED by MLflow's atexit
  hook (runs are made with the client, not the fluent API).
"""

from .dashboard import compare_page, experiment_page, run_page, serve_hint, ui_address
from .reap import reap
from .store import (
    EXPERIMENT_TAGS,
    StoreUnavailableError,
    TrackedRun,
    artifact_root,
    experiment_id,
    flatten_params,
    open_store,
    prepare_store,
    start_run,
    tracking_uri,
)

__all__ = [
    "EXPERIMENT_TAGS",
    "StoreUnavailableError",
    "TrackedRun",
    "artifact_root",
    "compare_page",
    "experiment_id",
    "experiment_page",
    "flatten_params",
    "open_store",
    "prepare_store",
    "reap",
    "run_page",
    "serve_hint",
    "start_run",
    "tracking_uri",
    "ui_address",
]
