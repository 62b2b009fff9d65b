"""Addresses of MLflow's UI pages for a sweep: its runs, and its methods side by side.

MLflow 3.18's UI keeps a "workflow type" per browser (local storage, default ``genai``): in it an
experiment opens on a trace onboarding page whatever the experiment's tags. The query parameter
``workflowType=machine_learning`` switches the UI to "Model training" (runs, compare view) and is
remembered, so every address here carries it (measured in its bundle, ``mlflow.workflowType``, and
in headless Chromium: tests/platform/test_dashboard.py).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from urllib.parse import quote, urlencode

#: where ``mlflow ui`` and ``platform/start_mlflow_server.sh`` serve by default
DEFAULT_UI = "http://127.0.0.1:5000"
_MODEL_TRAINING = {"workflowType": "machine_learning"}


def _is_server(tracking_uri: str) -> bool:
    return tracking_uri.startswith(("http://", "https://"))


def ui_address(tracking_uri: str) -> str:
    """The UI serving ``tracking_uri``: the server itself for an ``http(s)://`` URI, else
    :data:`DEFAULT_UI` (an embedded store is viewed with ``mlflow ui --backend-store-uri ...``)."""
    return tracking_uri.rstrip("/") if _is_server(tracking_uri) else DEFAULT_UI


def experiment_page(ui: str, experiment_id: str) -> str:
    """The experiment's runs table (a sweep's parent run with its children folded under it)."""
    return f"{ui}/#/experiments/{experiment_id}?{urlencode(_MODEL_TRAINING)}"


def run_page(ui: str, experiment_id: str, run_id: str) -> str:
    """One run's page (its params, metrics, artifacts)."""
    return f"{ui}/#/experiments/{experiment_id}/runs/{run_id}?{urlencode(_MODEL_TRAINING)}"


def serve_hint(tracking_uri: str) -> str:
    """How to serve ``tracking_uri`` at :func:`ui_address`: ``""`` for a tracking server (it is
    its own UI), else the ``mlflow ui`` command for the store."""
    return "" if _is_server(tracking_uri) else f"mlflow ui --backend-store-uri {tracking_uri}"


def compare_page(ui: str, experiment_id: str, run_ids: Sequence[str]) -> str:
    """MLflow's compare view of ``run_ids`` (one column per run, in this order: their params,
    tags and last metrics)."""
    query = {"runs": json.dumps(list(run_ids)), "experiments": json.dumps([experiment_id]), **_MODEL_TRAINING}
    return f"{ui}/#/compare-runs?{urlencode(query, quote_via=quote)}"
