"""Deliver a run's outbox file (:mod:`stlmarl.tracking.outbox`) once its MLflow store is back.

How to run::

    python -m stlmarl.tracking.flush runs/<run>/mlflow_outbox_<run id>.jsonl

Sends the metrics in their order (with their own steps and timestamps), uploads the kept
artifacts, tags the run ``tracking.delivered_late`` and ends it with the status it ended with.
The file shrinks as batches are accepted, so a second attempt after a failure sends nothing twice.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from mlflow import MlflowClient

from .outbox import BATCH, metric_of, upload


def deliver_file(path: str | Path, uri: str | None = None) -> dict[str, int | str]:
    """Deliver the outbox file at ``path`` to its store (or ``uri``); returns what it sent:
    ``{"run_id", "metrics", "artifacts", "end"}``. The file and its copies are removed after."""
    path = Path(path)
    header, *records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    run_id = header["run_id"]
    client = MlflowClient(uri or header["uri"])
    client.get_run(run_id)  # the run exists there (else MLflow's own error names it)
    metrics = [r for r in records if "metric" in r]
    rest = [r for r in records if "metric" not in r]
    for start in range(0, len(metrics), BATCH):
        chunk = metrics[start : start + BATCH]
        client.log_batch(run_id, metrics=[metric_of(r) for r in chunk])
        _rewrite(path, header, metrics[start + BATCH :] + rest)  # what is left, should the next fail
    artifacts = [r["artifact"] for r in rest if "artifact" in r]
    for local, artifact_path in artifacts:
        upload(client, run_id, local, artifact_path)
    end = next((r["end"] for r in rest if "end" in r), "")
    client.set_tag(run_id, "tracking.delivered_late", path.name)
    if end:
        client.set_terminated(run_id, status=end)
    path.unlink()
    shutil.rmtree(path.with_suffix(".files"), ignore_errors=True)
    return {"run_id": run_id, "metrics": len(metrics), "artifacts": len(artifacts), "end": end}


def _rewrite(path: Path, header: dict, records: list[dict]) -> None:
    path.write_text("\n".join(json.dumps(r) for r in [header, *records]) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m stlmarl.tracking.flush", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", type=Path, help="an outbox file, mlflow_outbox_<run id>.jsonl")
    parser.add_argument("--uri", help="deliver to this store instead of the one the file names")
    args = parser.parse_args(argv)
    if not args.file.is_file():
        parser.error(f"no outbox file {args.file}")
    sent = deliver_file(args.file, args.uri)
    print(
        f"run {sent['run_id']}: {sent['metrics']} metrics, {sent['artifacts']} artifacts delivered"
        + (f", ended {sent['end']}" if sent["end"] else "")
    )


if __name__ == "__main__":
    main()
