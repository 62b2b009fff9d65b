"""MLflow store, experiments and runs (see the package doc)."""

from __future__ import annotations

import collections
import contextlib
import fcntl
import math
import os
import signal
import threading
import time
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from mlflow import MlflowClient
from mlflow.entities import Metric, Param, RunStatus
from mlflow.exceptions import MlflowException

from .outbox import Outbox, quick_http_failures
from .reap import driver_tags

DEFAULT_DB = "mlflow.db"
_PARAM_LIMIT = 6000  # MLflow's longest param value


def tracking_uri() -> str:
    """``$MLFLOW_TRACKING_URI``, else ``sqlite:///<cwd>/mlflow.db``."""
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    return uri or f"sqlite:///{Path.cwd() / DEFAULT_DB}"


def _sqlite_path(uri: str) -> Path | None:
    """The database file of an SQLAlchemy SQLite URI (``sqlite:///rel.db``, ``sqlite:////abs.db``)."""
    prefix = "sqlite:///"
    return Path(uri[len(prefix) :]) if uri.startswith(prefix) else None


def artifact_root(uri: str) -> Path | None:
    """Where an SQLite store's experiments keep their artifacts: ``mlartifacts/`` beside the
    database (resolved); ``None`` for other stores (their server decides)."""
    path = _sqlite_path(uri)
    return (path.parent / "mlartifacts").resolve() if path is not None else None


def prepare_store(uri: str | None = None) -> MlflowClient:
    """The client of ``uri`` (default :func:`tracking_uri`), its store created if it is new.

    An SQLite store is opened under an exclusive lock on ``<db>.lock``: opening a new store runs
    MLflow's schema migrations, and two processes migrating one file at once corrupt it."""
    uri = uri or tracking_uri()
    path = _sqlite_path(uri)
    if path is None:
        quick_http_failures()
        client = MlflowClient(tracking_uri=uri)
        client.search_experiments(max_results=1)
        return client
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one creator; the others wait and find it made
        try:
            client = MlflowClient(tracking_uri=uri)
            client.search_experiments(max_results=1)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return client


class StoreUnavailableError(ConnectionError):
    """The tracking store does not answer (a server that is down), or MLflow cannot open its URI."""


def open_store(uri: str | None = None) -> MlflowClient:
    """:func:`prepare_store`, or :class:`StoreUnavailableError` in one line naming the URI: for
    the commands' door, before anything is trained or evaluated."""
    uri = uri or tracking_uri()
    try:
        return prepare_store(uri)
    except (MlflowException, ValueError, OSError) as exc:
        reason = str(exc).strip().splitlines()[0][:300]
        raise StoreUnavailableError(f"MLFLOW_TRACKING_URI {uri}: not a store that answers: {reason}") from None


#: MLflow 3 classes an experiment without this tag as a GenAI one (runs listed as "evaluation
#: runs"). The UI's GenAI *mode* is a browser setting besides: see :mod:`.dashboard`
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def experiment_id(client: MlflowClient, name: str) -> str:
    """The id of experiment ``name``, created if missing (artifacts beside an SQLite store; tagged
    :data:`EXPERIMENT_TAGS`)."""
    found = client.get_experiment_by_name(name)
    if found is not None:
        return found.experiment_id
    root = artifact_root(client.tracking_uri)
    location = (root / name).as_uri() if root is not None else None
    try:
        return client.create_experiment(name, artifact_location=location, tags=EXPERIMENT_TAGS)
    except Exception:  # created meanwhile by another driver
        found = client.get_experiment_by_name(name)
        if found is None:
            raise
        return found.experiment_id


def flatten_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> flat ``{"a.b": "value"}`` (MLflow params are flat strings)."""
    out: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_params(value, f"{name}."))
        else:
            out[name] = str(value)[:_PARAM_LIMIT]
    return out


class TrackedRun:
    """One MLflow run: params, metrics per step, artifacts. Metrics and artifacts go through its
    :attr:`outbox`: a store that stops answering mid-run loses none of them (:mod:`.outbox`);
    set ``outbox.directory`` to where its file should go (default: the working directory)."""

    def __init__(self, client: MlflowClient, run_id: str, experiment_id: str | None = None):
        self.client = client
        self.run_id = run_id
        self.experiment_id = experiment_id  # known without asking the store (which may be away at the end)
        self.outbox = Outbox(client, run_id)
        #: metric name -> how many NaN/inf values were not logged (also logged as ``tracking/non_finite``)
        self.non_finite: collections.Counter[str] = collections.Counter()

    def log_params(self, params: Mapping[str, Any]) -> None:
        items = [Param(k, v) for k, v in flatten_params(params).items()]
        for start in range(0, len(items), 100):  # MLflow takes at most 100 params per batch
            self.client.log_batch(self.run_id, params=items[start : start + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        """Finite numbers only: NaN/inf are not logged (MLflow stores them, its UI then breaks) but
        never silently: each is counted in :attr:`non_finite`, the total so far is logged as
        ``tracking/non_finite`` at that step, and a metric's first one is a warning naming it (a
        NaN loss must be visible)."""
        now = int(time.time() * 1000)
        items = []
        for key, value in metrics.items():
            number = float(value)
            if math.isfinite(number):
                items.append(Metric(key, number, now, int(step)))
                continue
            if not self.non_finite[key]:
                warnings.warn(f"metric {key!r} is {number} at step {step}: not logged (counted in tracking/non_finite)",
                              RuntimeWarning, stacklevel=2)  # fmt: skip
            self.non_finite[key] += 1
        if len(items) < len(metrics):
            items.append(Metric("tracking/non_finite", float(self.non_finite.total()), now, int(step)))
        self.outbox.send(items)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.outbox.log_artifact(path, artifact_path)

    def set_tag(self, key: str, value: Any) -> None:
        self.client.set_tag(self.run_id, key, str(value))


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that the run is closed as KILLED."""


@contextlib.contextmanager
def start_run(
    experiment: str,
    run_name: str,
    *,
    params: Mapping[str, Any] | None = None,
    tags: Mapping[str, str] | None = None,
    uri: str | None = None,
    run_id: str | None = None,
) -> Iterator[TrackedRun]:
    """A new run in ``experiment`` (or, with ``run_id``, that unfinished run again: RUNNING, its
    params kept, ``params`` not logged again), tagged with this process as its driver
    (:func:`stlmarl.tracking.reap.driver_tags`); ends FINISHED, FAILED (exception) or KILLED
    (Ctrl-C, SIGTERM)."""
    client = prepare_store(uri)
    tags = {**(tags or {}), **driver_tags()}  # who runs it, for stlmarl.tracking.reap
    if run_id is None:
        run = client.create_run(experiment_id(client, experiment), run_name=run_name, tags=tags)
    else:
        run = client.get_run(run_id)
        client.update_run(run_id, status=RunStatus.to_string(RunStatus.RUNNING))
        for key, value in tags.items():
            client.set_tag(run_id, key, value)
        params = None
    tracked = TrackedRun(client, run.info.run_id, run.info.experiment_id)

    def on_sigterm(signum, frame):
        raise _Terminated()

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, on_sigterm) if main_thread else None
    status = RunStatus.to_string(RunStatus.FAILED)
    try:
        if params:
            tracked.log_params(params)
        yield tracked
        status = RunStatus.to_string(RunStatus.FINISHED)
    except (KeyboardInterrupt, _Terminated):
        status = RunStatus.to_string(RunStatus.KILLED)
        raise
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        tracked.outbox.close(status)  # else its file keeps the end for stlmarl.tracking.flush
