"""The local Ray the jobs start (``stlmarl.local_ray``): every socket on 127.0.0.1, as the
platform's head (``test_job_submit.py``). A process starts one and holds it while its sockets are
listed, as ``ss -ltnp`` would; a local training and a local sweep are checked the same way in
``tests/jobs/test_training_faults.py`` and ``tests/jobs/test_sweep.py``."""

from __future__ import annotations

import os
import subprocess
import sys

from stlmarl.local_ray import CLUSTER_MODE_VARIABLE

from .servers import ROOT, assert_loopback_only, ray_sockets, stop

HOLDER = f"""
import os, sys
import ray
from stlmarl.local_ray import start_local_ray
start_local_ray()
@ray.remote
def node_ip():
    return ray.util.get_node_ip_address()
print(ray.get(node_ip.remote()), os.environ.get({CLUSTER_MODE_VARIABLE!r}), flush=True)
sys.stdin.read()  # until the test closes stdin
"""


def test_a_local_ray_listens_on_loopback_only_and_leaves_the_environment_as_it_was():
    env = {k: v for k, v in os.environ.items() if k not in {"RAY_ADDRESS", CLUSTER_MODE_VARIABLE}}
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER],
        cwd=ROOT,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        node_ip, variable = holder.stdout.readline().split()  # a worker ran: the node is up
        sockets = ray_sockets(holder.pid)
        names = {name for name, _, _ in sockets}
        assert {"gcs_server", "raylet", "ray::DashboardAgent", "ray::RuntimeEnvAgent"} <= names, sockets
        assert any(name.startswith("ray::") and "Agent" not in name for name in names), sockets  # a worker
        assert_loopback_only(sockets)
        assert node_ip == "127.0.0.1"
        assert variable == "None"  # cluster mode is off only while ray.init runs
    finally:
        holder.stdin.close()
        stop(holder, grace=30)
