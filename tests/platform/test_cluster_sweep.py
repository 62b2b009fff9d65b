"""A two-node Ray cluster on this machine (the platform's head and worker scripts, 1 CPU each,
token auth), a sweep submitted with `ray job submit`: its cells run on different nodes."""

from __future__ import annotations

import json
import subprocess
import time

import pytest
from mlflow import MlflowClient

from tests.jobs.experiments import tiny_experiment

from .servers import ROOT, free_port, head_env, interface_address, ray_cli, ray_status, serving, stop, submit


def alive_nodes(env: dict) -> int:
    active = ray_status(env).stdout.split("Active:")[-1].split("Pending:")[0]
    return sum(1 for line in active.splitlines() if "node_" in line)


@pytest.mark.slow
def test_a_submitted_sweep_runs_its_cells_on_both_nodes(tmp_path):
    env = head_env(tmp_path, num_cpus=1, node_ip=interface_address())  # a head that takes worker nodes
    experiment = tiny_experiment(tmp_path, "two_nodes", checkpoint_every=0)
    db = tmp_path / "mlflow.db"
    with serving("start_ray_head.sh", env, int(env["RAY_DASHBOARD_PORT"]), tmp_path / "head.log"):
        worker_env = {
            **env,
            "RAY_HEAD_ADDRESS": f"{env['RAY_NODE_IP']}:{env['RAY_HEAD_PORT']}",
            "RAY_DASHBOARD_AGENT_LISTEN_PORT": str(free_port()),
        }
        with open(tmp_path / "worker.log", "w") as log:
            worker = subprocess.Popen(
                ["bash", str(ROOT / "platform" / "start_ray_worker.sh")],
                env=worker_env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            deadline = time.monotonic() + 120
            while alive_nodes(env) < 2:
                assert worker.poll() is None, (tmp_path / "worker.log").read_text()[-2000:]
                assert time.monotonic() < deadline, "the worker node never joined"
                time.sleep(2)
            runtime_env = json.dumps({"env_vars": {"MLFLOW_TRACKING_URI": f"sqlite:///{db}"}})
            submitted = submit(
                env,
                "--submission-id",
                "stlmarl-test-sweep",
                "--working-dir",
                ".",
                "--runtime-env-json",
                runtime_env,
                "--",
                "python",
                "-m",
                "jobs.sweep",
                str(experiment),
            )
            status = ray_cli(env, "status", "stlmarl-test-sweep")
            assert "succeeded" in (status.stdout + status.stderr).lower(), (
                submitted.stdout[-3000:] + submitted.stderr[-3000:]
            )
        finally:
            stop(worker)
    client = MlflowClient(f"sqlite:///{db}")
    (mlflow_experiment,) = [e for e in client.search_experiments() if e.name == "simple_coordination2"]
    children = [r for r in client.search_runs([mlflow_experiment.experiment_id]) if "cell" in r.data.tags]
    assert sorted(r.data.tags["method"] for r in children) == ["mappo", "stl_guided"]
    assert all(r.info.status == "FINISHED" for r in children)
    nodes = {r.data.tags["ray_node"] for r in children}
    assert len(nodes) == 2, nodes  # one cell per node: each holds one CPU
