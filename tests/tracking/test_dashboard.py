"""The addresses of MLflow UI pages (the pages themselves: tests/platform/test_dashboard.py)."""

from __future__ import annotations

import json
from urllib.parse import parse_qs, urlsplit

from stlmarl.tracking import compare_page, experiment_page, run_page, serve_hint, ui_address


def test_the_ui_of_a_server_is_the_server_and_of_a_file_store_mlflow_ui():
    assert ui_address("http://10.0.0.5:5000/") == "http://10.0.0.5:5000"
    assert ui_address("https://mlflow.example.org") == "https://mlflow.example.org"
    assert ui_address("sqlite:////tmp/mlflow.db") == "http://127.0.0.1:5000"


def test_a_file_store_is_served_with_mlflow_ui_and_a_server_needs_nothing():
    assert serve_hint("sqlite:////tmp/mlflow.db") == "mlflow ui --backend-store-uri sqlite:////tmp/mlflow.db"
    assert serve_hint("http://127.0.0.1:5000") == ""


def fragment_query(url: str) -> tuple[str, dict[str, list[str]]]:
    """The page and the query of a hash-routed address (``.../#/page?query``)."""
    route, _, query = urlsplit(url).fragment.partition("?")
    return route, parse_qs(query)


def test_the_pages_open_in_model_training_mode():
    route, query = fragment_query(experiment_page("http://127.0.0.1:5000", "7"))
    assert route == "/experiments/7"
    assert query == {"workflowType": ["machine_learning"]}
    route, query = fragment_query(run_page("http://127.0.0.1:5000", "7", "ab12"))
    assert route == "/experiments/7/runs/ab12"
    assert query == {"workflowType": ["machine_learning"]}


def test_the_compare_page_lists_the_runs_in_order():
    url = compare_page("http://127.0.0.1:5000", "7", ["b2", "a1"])
    assert url.startswith("http://127.0.0.1:5000/#/compare-runs?")
    route, query = fragment_query(url)
    assert route == "/compare-runs"
    assert json.loads(query["runs"][0]) == ["b2", "a1"]
    assert json.loads(query["experiments"][0]) == ["7"]
    assert query["workflowType"] == ["machine_learning"]
