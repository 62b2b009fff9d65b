"""A sweep cell's environment: its Ray task starts with the tracking store and a fixed string
hash seed, so that two runs of one cell are the same training (something on a training's path
iterates sets of strings)."""

from __future__ import annotations

import os
import subprocess
import sys

import ray

from jobs.sweep import HASH_SEED, cell_env

PROBE = "agent_0"


def _hash_in_a_new_interpreter(seed: str) -> int:
    env = {**os.environ, "PYTHONHASHSEED": seed}
    out = subprocess.run(
        [sys.executable, "-c", f"print(hash({PROBE!r}))"], env=env, capture_output=True, text=True, check=True
    )
    return int(out.stdout)


@ray.remote(num_cpus=0)
def _seen_by_a_cell() -> tuple[int, str | None, str | None]:
    return hash(PROBE), os.environ.get("PYTHONHASHSEED"), os.environ.get("MLFLOW_TRACKING_URI")


def test_a_cells_task_hashes_strings_with_the_fixed_seed(ray_session):
    uri = "sqlite:////nowhere/mlflow.db"
    seen_hash, seen_seed, seen_uri = ray.get(
        _seen_by_a_cell.options(runtime_env={"env_vars": cell_env(uri)}).remote(), timeout=120
    )
    assert (seen_seed, seen_uri) == (HASH_SEED, uri)
    assert seen_hash == _hash_in_a_new_interpreter(HASH_SEED)  # the interpreter started with it
    assert _hash_in_a_new_interpreter("1") != seen_hash  # another seed, another order
