"""Runs whose driver is gone: found by the driver tags every run carries, marked FAILED.

MLflow leaves a run RUNNING when its process dies without a word (SIGKILL, a lost node, the
machine's power): nothing else can tell it ended. Every run made with
:func:`stlmarl.tracking.start_run` carries its driver's identity as tags (:func:`driver_tags`:
``driver.host``, ``driver.pid``, ``driver.started``, the process's start time in seconds since
the epoch, which tells a reused PID from the driver). A RUNNING run is *orphaned* when

- its driver ran on this host and that process no longer exists (or the PID now belongs to a
  process started at another time), or
- its driver ran on another host (or the run has no driver tags) and it logged nothing for
  ``stale_after_s`` (its last metric's time, else its start time).

:func:`reap` marks orphaned runs FAILED, with the tag ``reaped`` saying why; a reaped run can still
be continued from its last checkpoint (``python -m jobs.train --resume <run id>``, a sweep run
again). ``python -m jobs.reap`` and every sweep's start call it.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass

import psutil
from mlflow import MlflowClient
from mlflow.entities import RunStatus, ViewType

STALE_AFTER_S = 3600.0  # a run of another host silent this long is orphaned
METRICS_LOOKED_AT = 3  # metric histories read for a run's last activity (each iteration logs them all)


def driver_tags(pid: int | None = None) -> dict[str, str]:
    """The tags naming the process ``pid`` (default: this one) as a run's driver."""
    process = psutil.Process(pid or os.getpid())
    return {
        "driver.host": socket.gethostname(),
        "driver.pid": str(process.pid),
        "driver.started": f"{process.create_time():.2f}",
    }


def driver_alive(tags: dict[str, str]) -> bool | None:
    """Whether the driver named by ``tags`` still runs: True or False for a driver of this host,
    None when this host cannot tell (another host's, or no driver tags)."""
    if tags.get("driver.host") != socket.gethostname() or "driver.pid" not in tags:
        return None
    try:
        process = psutil.Process(int(tags["driver.pid"]))
        if process.status() == psutil.STATUS_ZOMBIE:
            return False
        return abs(process.create_time() - float(tags.get("driver.started", "nan"))) < 1.0
    except psutil.NoSuchProcess:
        return False


@dataclass(frozen=True)
class Orphan:
    """A RUNNING run whose driver is gone."""

    run_id: str
    run_name: str
    experiment: str
    reason: str

    def __str__(self) -> str:
        return f"run {self.run_id} ({self.experiment}/{self.run_name}): {self.reason}"


def last_activity(client: MlflowClient, run) -> float:
    """Seconds since the epoch of ``run``'s last logged metric (else its start)."""
    latest = run.info.start_time or 0
    for key in sorted(run.data.metrics)[:METRICS_LOOKED_AT]:
        history = client.get_metric_history(run.info.run_id, key)
        latest = max([latest, *(point.timestamp for point in history)])
    return latest / 1000.0


def orphaned_runs(
    client: MlflowClient, experiments: list[str] | None = None, *, stale_after_s: float = STALE_AFTER_S
) -> list[Orphan]:
    """The orphaned runs of ``experiments`` (names; None: every experiment of the store)."""
    found = client.search_experiments(view_type=ViewType.ACTIVE_ONLY)
    by_id = {e.experiment_id: e.name for e in found if experiments is None or e.name in experiments}
    if not by_id:
        return []
    running = client.search_runs(
        list(by_id), filter_string=f"attributes.status = '{RunStatus.to_string(RunStatus.RUNNING)}'"
    )
    orphans, now = [], time.time()
    for run in running:
        tags = run.data.tags
        alive = driver_alive(tags)
        if alive is None:
            silent = now - last_activity(client, run)
            if silent < stale_after_s:
                continue
            where = f"on {tags['driver.host']}" if "driver.host" in tags else "(no driver tags)"
            reason = f"driver {where} silent for {silent / 3600:.1f} h"
        elif alive:
            continue
        else:
            reason = f"driver process {tags['driver.pid']} on {tags['driver.host']} is gone"
        orphans.append(Orphan(run.info.run_id, run.info.run_name, by_id[run.info.experiment_id], reason))
    return orphans


def reap(
    client: MlflowClient, experiments: list[str] | None = None, *, stale_after_s: float = STALE_AFTER_S
) -> list[Orphan]:
    """Mark the orphaned runs of ``experiments`` FAILED (tag ``reaped``: why); returns them."""
    orphans = orphaned_runs(client, experiments, stale_after_s=stale_after_s)
    for orphan in orphans:
        client.set_tag(orphan.run_id, "reaped", orphan.reason)
        client.set_terminated(orphan.run_id, status=RunStatus.to_string(RunStatus.FAILED))
    return orphans
