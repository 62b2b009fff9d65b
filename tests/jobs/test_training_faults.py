"""A real training (``python -m jobs.train`` on its own local Ray) against a real MLflow server
(platform/start_mlflow_server.sh), with two faults injected mid-training: the server stopped by
its PID and started again on the same store, and an env runner killed by its PID. The run ends
FINISHED, holding every iteration's metrics once, in order, and the runner's restart counted."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import psutil
import pytest
from mlflow import MlflowClient

from stlmarl.rllib.quiet import DROPPED
from tests.platform.servers import (
    ROOT,
    assert_loopback_only,
    free_port,
    group_alive,
    mlflow_env,
    ray_sockets,
    serving,
)

BATCH, ITERATIONS = 256, 80
ITERATION = re.compile(r"^iter\s+(\d+)\s")


class Output:
    """The driver's output lines, read by a thread (a hung driver cannot hang the test)."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(process,), daemon=True)
        self._thread.start()

    def _read(self, process: subprocess.Popen) -> None:
        for line in process.stdout:
            self._queue.put(line)
        self._queue.put(None)

    def wait_for_iteration(self, n: int, timeout: float = 300) -> None:
        """Until the driver printed its ``n``-th iteration's line."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=1)
            except queue.Empty:
                continue
            assert line is not None, "the training ended early:\n" + "".join(self.lines[-40:])
            self.lines.append(line)
            found = ITERATION.match(line)
            if found and int(found.group(1)) >= n:
                return
        raise AssertionError(f"no iteration {n} within {timeout} s:\n" + "".join(self.lines[-40:]))

    def rest(self) -> str:
        self._thread.join(timeout=60)
        while not self._queue.empty():
            line = self._queue.get()
            if line is not None:
                self.lines.append(line)
        return "".join(self.lines)


#: the env runner actors' class: jobs.train's default sampler is the batched one
RUNNER = "BatchedEnvRunner"


def env_runner_pids(driver: int) -> list[int]:
    """The PIDs of the driver's env runner actors (children of its local Ray's raylet)."""
    pids = []
    for process in psutil.Process(driver).children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if RUNNER in " ".join(process.cmdline()):
                pids.append(process.pid)
    return pids


@pytest.mark.slow  # about three minutes: a 20,480-step training, the server started twice
def test_a_training_rides_out_a_server_outage_and_a_killed_env_runner(tmp_path):
    port = free_port()
    server_env = mlflow_env(port, f"sqlite:///{tmp_path / 'server.db'}", tmp_path / "artifacts")
    uri = f"http://127.0.0.1:{port}"
    driver_env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    driver_env["MLFLOW_TRACKING_URI"] = uri
    command = [
        sys.executable,
        "-m",
        "jobs.train",
        "--env-steps",
        str(BATCH * ITERATIONS),
        "--train-batch-size",
        str(BATCH),
        "--envs-per-runner",
        "1",
        "--eval-episodes",
        "0",
        "--checkpoint-every",
        "0",
        "--output",
        str(tmp_path / "runs"),
    ]
    driver = None
    try:
        with serving("start_mlflow_server.sh", server_env, port, tmp_path / "server0.log", group_first=True):
            driver = subprocess.Popen(
                command,
                cwd=ROOT,
                env=driver_env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            output = Output(driver)
            output.wait_for_iteration(3)
            sockets = ray_sockets(driver.pid, settle=0)  # the training's own local Ray, on loopback only
            assert sum(RUNNER in name for name, _, _ in sockets) >= 2, sockets
            assert_loopback_only(sockets)
        # the server is gone (stopped by its PID): the training goes on
        output.wait_for_iteration(6)
        runners = env_runner_pids(driver.pid)
        assert len(runners) == 2, runners
        os.kill(runners[0], signal.SIGKILL)
        output.wait_for_iteration(8)
        with serving("start_mlflow_server.sh", server_env, port, tmp_path / "server1.log", group_first=True):
            assert driver.wait(timeout=600) == 0, output.rest()[-5000:]
            text = output.rest()
            client = MlflowClient(uri)
            (experiment,) = [e for e in client.search_experiments() if e.name == "traffic_jam"]
            (run,) = client.search_runs([experiment.experiment_id])
            assert run.info.status == "FINISHED"
            steps = [p.step for p in client.get_metric_history(run.info.run_id, "time/env_steps_per_s")]
            printed = [line for line in text.splitlines() if ITERATION.match(line)]
            assert len(steps) == len(printed)  # every iteration, none twice
            assert steps == sorted(set(steps))
            assert steps[-1] >= BATCH * ITERATIONS
            restarts = client.get_metric_history(run.info.run_id, "train/env_runner_restarts")
            assert max(p.value for p in restarts) >= 1
            assert "MLflow store unreachable" in text
            for dropped in DROPPED.values():  # stlmarl.rllib.quiet, in the driver and the runners
                assert dropped not in text
            assert not list((tmp_path / "runs").glob("*/mlflow_outbox_*.jsonl"))  # all delivered
    finally:
        if driver is not None and group_alive(driver.pid):
            os.killpg(driver.pid, signal.SIGKILL)
