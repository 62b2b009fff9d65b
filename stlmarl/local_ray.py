"""A local Ray whose every server listens on 127.0.0.1 only.

``ray.init(address="local")`` starts its GCS, raylet, agents and workers on the machine's
interface address (and gRPC on every interface): Ray 2.61 turns a loopback node address into
that address unless its "cluster mode" is off (``ray._private.services.resolve_ip_for_localhost``
-> ``get_node_ip_address``, which reads ``ray_constants.ENABLE_RAY_CLUSTER``, itself read from
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` once, when ``ray`` is first imported). For the time of
``ray.init`` only, cluster mode is off here and the node address is 127.0.0.1: every socket of
the new instance is then on loopback (``tests/platform/test_local_ray.py`` lists them, as
``ss -ltnp`` would), as ``platform/start_ray_head.sh`` does for a head. Nothing is left changed
after: a later ``ray start --address`` from this process's environment still joins clusters.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from unittest import mock

LOOPBACK = "127.0.0.1"
CLUSTER_MODE_VARIABLE = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: the CPUs of the local Ray that jobs start when they join no cluster (the platform's 2 cores)
LOCAL_CPUS = 2


def start_local_ray(num_cpus: int = LOCAL_CPUS, **options) -> None:
    """Start a new local Ray (``address="local"``: never a head another process started) on
    ``num_cpus`` CPUs, without the dashboard, bound to 127.0.0.1; ``options`` go to ``ray.init``
    (e.g. ``log_to_driver=False``)."""
    import ray

    options = {"include_dashboard": False, **options}
    with loopback_only():
        ray.init(address="local", num_cpus=num_cpus, _node_ip_address=LOOPBACK, **options)


@contextlib.contextmanager
def loopback_only() -> Iterator[None]:
    """Ray's cluster mode off, in this process and in the processes it starts meanwhile."""
    from ray._private import ray_constants

    before = os.environ.get(CLUSTER_MODE_VARIABLE)
    os.environ[CLUSTER_MODE_VARIABLE] = "0"
    try:
        with mock.patch.object(ray_constants, "ENABLE_RAY_CLUSTER", False):
            yield
    finally:
        if before is None:
            os.environ.pop(CLUSTER_MODE_VARIABLE, None)
        else:
            os.environ[CLUSTER_MODE_VARIABLE] = before
