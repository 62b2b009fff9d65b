"""What a run could not hand to its MLflow store yet: metrics in logging order, artifacts, its end.

A tracking server that goes away mid-training must not kill the training or lose a metric. Every
metric a :class:`~stlmarl.tracking.store.TrackedRun` logs goes through its :class:`Outbox`:
handed to the store at once while it answers; while it does not, kept in order with its own
step and timestamp (at most :data:`MEMORY_LIMIT` in memory, the rest appended to the outbox
file), and sent again at the next log call after :data:`RETRY_EVERY_S`. Artifacts that fail to
upload are copied beside the outbox file. If the store is still away when the run ends, the
outbox file ``<dir>/mlflow_outbox_<run id>.jsonl`` keeps everything, the run's end status
included, and ``python -m stlmarl.tracking.flush <file>`` delivers it later (tagging the run
``tracking.delivered_late``).

MLflow's own asynchronous logging (``synchronous=False``) is no substitute: a batch that fails is
logged as an error and dropped (``AsyncLoggingQueue._log_batch`` sets the exception on the
batch, which only a caller waiting on its future sees), and its client retries a failed request
7 times over about 4 minutes first, stalling the training. The outbox sends each batch in the
training's own thread with few retries (:data:`HTTP_RETRIES`), and keeps what did not go.

File format (JSON lines): a header ``{"run_id", "uri"}``, then ``{"metric": [key, value,
timestamp_ms, step]}``, ``{"artifact": [local path, artifact_path]}`` and last
``{"end": status}``. A batch the server stored but whose answer was lost is sent twice (MLflow's
``log_batch`` is not idempotent): the one way a step can appear twice.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
import time
import warnings
from pathlib import Path

from mlflow import MlflowClient
from mlflow.entities import Metric

MEMORY_LIMIT = 100_000  # metrics kept in memory while the store is away (then: the file)
RETRY_EVERY_S = 20.0  # while the store is away, a log call tries it again at most this often
HTTP_RETRIES = "1"  # MLflow's client retries per request against a server (default 7: ~4 min)
BATCH = 900  # MLflow takes at most 1000 metrics per log_batch


def metric_record(metric: Metric) -> dict:
    """A metric as a line of the outbox file (module doc)."""
    return {"metric": [metric.key, metric.value, metric.timestamp, metric.step]}


def metric_of(record: dict) -> Metric:
    """The metric of a ``{"metric": [...]}`` line."""
    key, value, timestamp, step = record["metric"]
    return Metric(key, value, timestamp, step)


def upload(client: MlflowClient, run_id: str, local: str | Path, artifact_path: str | None) -> None:
    """A file, or a folder's contents, as artifacts of ``run_id`` under ``artifact_path``."""
    if Path(local).is_dir():
        client.log_artifacts(run_id, str(local), artifact_path)
    else:
        client.log_artifact(run_id, str(local), artifact_path)


def quick_http_failures() -> None:
    """Few retries per request against a tracking server (the outbox keeps what fails), unless
    the user set ``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` themselves."""
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", HTTP_RETRIES)


class Outbox:
    """A run's metrics and artifacts on their way to ``client``, in order (module doc)."""

    def __init__(self, client: MlflowClient, run_id: str, directory: str | Path | None = None):
        self.client = client
        self.run_id = run_id
        self.directory = Path(directory) if directory is not None else Path.cwd()
        self.pending: collections.deque[Metric] = collections.deque()
        self.artifacts: list[tuple[str, str | None]] = []
        self.away_since: float | None = None  # monotonic time of the first failure, while away
        self.next_try = 0.0

    @property
    def path(self) -> Path:
        return self.directory / f"mlflow_outbox_{self.run_id}.jsonl"

    def send(self, metrics: list[Metric]) -> None:
        """Queue ``metrics`` behind everything still waiting, then deliver what the store takes."""
        if self.path.exists() or len(self.pending) + len(metrics) > MEMORY_LIMIT:
            self._append([metric_record(m) for m in metrics])
        else:
            self.pending.extend(metrics)
        self.deliver()

    def deliver(self, *, force: bool = False) -> bool:
        """Hand the waiting metrics to the store (memory first, then the file: logging order);
        ``False`` if the store is away (then not tried again before :data:`RETRY_EVERY_S`, unless
        ``force``)."""
        if self.away_since is not None and not force and time.monotonic() < self.next_try:
            return False
        try:
            self._deliver_memory()
            if self.path.exists():
                self._load_file()
                self._deliver_memory()
            for local, artifact_path in list(self.artifacts):
                upload(self.client, self.run_id, local, artifact_path)
                self.artifacts.remove((local, artifact_path))
        except Exception as exc:  # any failure of the store: keep everything, try later
            self._mark_away(exc)
            return False
        if self.away_since is not None:
            away = time.monotonic() - self.away_since
            print(f"MLflow store back after {away:.0f} s: waiting metrics delivered", flush=True)
            self.away_since = None
        return True

    def log_artifact(self, path: str | Path, artifact_path: str | None) -> None:
        """Upload now, else keep a copy beside the outbox file for later."""
        try:
            if self.away_since is not None:
                raise ConnectionError("the store is away")
            upload(self.client, self.run_id, path, artifact_path)
        except Exception as exc:
            self._mark_away(exc)
            copy = self.directory / f"mlflow_outbox_{self.run_id}.files" / str(len(self.artifacts)) / Path(path).name
            copy.parent.mkdir(parents=True, exist_ok=True)
            if Path(path).is_dir():
                shutil.copytree(path, copy)
            else:
                shutil.copy2(path, copy)
            self.artifacts.append((str(copy), artifact_path))

    def close(self, status: str, *, attempts: int = 3, pause_s: float = 2.0) -> bool:
        """End the run ``status``: deliver (a few attempts), then set it terminated. If the store
        is still away, write everything to :attr:`path` for ``stlmarl.tracking.flush`` and
        return ``False``."""
        for attempt in range(attempts):
            if self.deliver(force=True):
                try:
                    self.client.set_terminated(self.run_id, status=status)
                    return True
                except Exception as exc:
                    self._mark_away(exc)
            if attempt + 1 < attempts:
                time.sleep(pause_s)
        waiting = list(self.pending)
        self.pending.clear()
        self._append([metric_record(m) for m in waiting], front=True)
        self._append([{"artifact": list(a)} for a in self.artifacts] + [{"end": status}])
        print(
            f"MLflow store unreachable at the end of run {self.run_id}: everything it did not take is in "
            f"{self.path}; deliver it with: python -m stlmarl.tracking.flush {self.path}",
            flush=True,
        )
        return False

    # ------------------------------------------------------------------ internals
    def _mark_away(self, exc: Exception) -> None:
        now = time.monotonic()
        if self.away_since is None:
            self.away_since = now
            warnings.warn(
                f"MLflow store unreachable ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}): "
                f"keeping metrics in order until it is back (trying every {RETRY_EVERY_S:.0f} s)",
                RuntimeWarning,
                stacklevel=3,
            )
        self.next_try = now + RETRY_EVERY_S

    def _deliver_memory(self) -> None:
        while self.pending:
            chunk = [self.pending[i] for i in range(min(BATCH, len(self.pending)))]
            self.client.log_batch(self.run_id, metrics=chunk)
            for _ in chunk:
                self.pending.popleft()

    def _load_file(self) -> None:
        """The file's metrics into memory (it is read whole, then removed: memory was empty)."""
        for line in self.path.read_text().splitlines()[1:]:
            record = json.loads(line)
            if "metric" in record:
                self.pending.append(metric_of(record))
        self.path.unlink()

    def _append(self, records: list[dict], *, front: bool = False) -> None:
        """Records to the file (a header first if it is new); ``front``: before its metrics."""
        header = {"run_id": self.run_id, "uri": self.client.tracking_uri}
        lines = self.path.read_text().splitlines()[1:] if self.path.exists() else []
        new = [json.dumps(r) for r in records]
        lines = new + lines if front else lines + new
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path.write_text("\n".join([json.dumps(header), *lines]) + "\n")
