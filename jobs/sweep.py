"""Run an experiment file's trainings on Ray, one MLflow child run each, resumable; then its report.

How to run::

    python -m jobs.sweep experiments/traffic_jam_quick.yaml       # here: local Ray, 2 CPUs
    python -m jobs.sweep experiments/traffic_jam_quick.yaml       # again: only what is unfinished
    ray job submit --working-dir . -- python -m jobs.sweep experiments/traffic_jam.yaml  # a cluster

Each (method, seed) of the experiment (:mod:`jobs.experiment`) is a *cell*: one
:func:`jobs.train.train` run in a Ray task inside its own placement group (:func:`cell_bundles`:
1 CPU per env runner, the learner sharing them as in ``jobs.train`` alone; 1 CPU for a cell that
samples itself, the layout of :data:`jobs.experiment.CELL_LAYOUT`). Ray's scheduler starts a cell
once its bundles fit: on 2 cores two such cells at a time (:func:`cells_at_once`), on a cluster as
many as fit, each on one node (``STRICT_PACK``). No scheduler of ours: all cells are submitted at
once.

MLflow (the scenario's experiment, tagged ``mlflow.experimentKind=custom_model_development``): a
parent run named after the sweep (tag ``sweep``), and a child run per cell
(``mlflow.parentRunId``; tags ``sweep``, ``cell``, ``method``, ``algorithm``, ``reward``,
``shield``, ``seed``, ``ray_node``); at the end the sweep prints the addresses of its runs and of
their compare view in MLflow's UI (:mod:`stlmarl.tracking.dashboard`). A cell's identity ``cell``
is a hash of what defines it as an experiment (:func:`cell_id`; adding a field to ``TrainConfig``
or moving the checkpoints changes no cell's). Run again after a crash, a Ctrl-C or a SIGKILL:
a cell whose child run is FINISHED is skipped, an unfinished one continues from its last
checkpoint in the same run (:func:`jobs.resume.resumable`), a missing one starts; no cell is
trained twice. At its start the sweep marks FAILED the runs of its experiment whose driver is gone
(:mod:`stlmarl.tracking.reap`: a killed sweep's, a killed ``jobs.train``'s).
Checkpoints go to ``<train.output>/<run>``, resolved on the driver: resuming a cell on another
node needs that directory on a shared filesystem. At the end the sweep's report
(:mod:`jobs.report`) goes to ``reports/<sweep>/`` and to the parent run's artifacts.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import time
from pathlib import Path

from mlflow import MlflowClient
from tqdm import tqdm

from jobs.experiment import Experiment, load_or_exit
from jobs.report import write_report
from jobs.resume import resumable
from jobs.run_config import TrainConfig, dumps_identity
from jobs.train import init_ray, train
from stlmarl.tracking import (
    EXPERIMENT_TAGS,
    compare_page,
    experiment_id,
    experiment_page,
    prepare_store,
    reap,
    serve_hint,
    tracking_uri,
    ui_address,
)
from stlmarl.tracking.reap import driver_tags

PARENT = "mlflow.parentRunId"
LEARNER_MEMORY = 512 * 2**20  # bytes reserved for a cell's learner process


def cell_id(config: TrainConfig) -> str:
    """A cell's identity: a hash of what defines it as an experiment
    (:meth:`~jobs.run_config.TrainConfig.identity`: scenario, method, seed, budget, settings,
    the spec's content; not where it logs), 16 hex digits."""
    return hashlib.sha256(dumps_identity(config).encode()).hexdigest()[:16]


def parent_run(client: MlflowClient, experiment: str, sweep: str) -> str:
    """The sweep's parent run in ``experiment`` (the one a previous attempt made, else a new one)."""
    exp_id = experiment_id(client, experiment)
    for key, value in EXPERIMENT_TAGS.items():  # also on an experiment made before they were set
        client.set_experiment_tag(exp_id, key, value)
    found = client.search_runs([exp_id], filter_string=f"tags.sweep = '{sweep}' and tags.role = 'sweep'")
    driver = driver_tags()  # this process, for stlmarl.tracking.reap
    if found:
        run_id = found[0].info.run_id
        client.update_run(run_id, status="RUNNING")
        for key, value in driver.items():
            client.set_tag(run_id, key, value)
        return run_id
    return client.create_run(exp_id, run_name=sweep, tags={"sweep": sweep, "role": "sweep", **driver}).info.run_id


def child_runs(client: MlflowClient, experiment: str, parent: str) -> dict[str, tuple[str, str]]:
    """The sweep's child runs: cell id -> (run id, status), the latest of each cell."""
    found = client.get_experiment_by_name(experiment)
    runs = client.search_runs(
        [found.experiment_id], filter_string=f"tags.`{PARENT}` = '{parent}'", order_by=["attributes.start_time ASC"]
    )
    return {r.data.tags["cell"]: (r.info.run_id, r.info.status) for r in runs if "cell" in r.data.tags}


def cell_bundles(config: TrainConfig) -> list[dict[str, float]]:
    """A cell's placement group, laid out as RLlib places an algorithm in one: bundle 0 for the
    learner (the driver of the training), bundle ``i`` for env runner ``i``. The learner shares
    the runners' cores, as in ``jobs.train`` alone (2 runners on 2 CPUs), so its bundle holds
    memory, not a CPU; with no remote runners the learner samples itself and takes the CPU."""
    if config.env_runners == 0:
        return [{"CPU": 1}]
    return [{"memory": LEARNER_MEMORY}] + [{"CPU": 1}] * config.env_runners


#: the string hash seed of every cell's processes: something on a training's path depends on the
#: iteration order of string sets (not located; RLlib's episodes keep agent ids in sets), so
#: without a fixed seed two runs of one cell differ from the first update on (measured: the same
#: training twice with one hash seed: the same entropy to the last bit; with two: 1.9619 against
#: 1.9533 after the first iteration)
HASH_SEED = "0"


def cell_env(uri: str) -> dict[str, str]:
    """The environment variables of a cell's Ray task (and the env runners it starts): the
    tracking store, and :data:`HASH_SEED` (read when the worker's interpreter starts)."""
    return {"MLFLOW_TRACKING_URI": uri, "PYTHONHASHSEED": HASH_SEED}


def cells_at_once(config: TrainConfig, cpus: int) -> int:
    """How many trainings laid out as ``config`` (:func:`cell_bundles`) run side by side on
    ``cpus`` CPUs (at least one)."""
    need = sum(bundle.get("CPU", 0) for bundle in cell_bundles(config))
    return max(1, int(cpus // need)) if need else 1


def run_cell(config: TrainConfig, tags: dict[str, str], resume_run: str | None) -> str:
    """One cell, in its Ray task: a new training, or ``resume_run`` continued. Returns its run id."""
    import ray

    tags = {**tags, "ray_node": ray.get_runtime_context().get_node_id()}
    if resume_run is None:
        return train(config, tags=tags)
    resumed_config, resume = resumable(resume_run)
    return train(resumed_config, resume, tags=tags)


def sweep(experiment: Experiment, *, uri: str | None = None, reports: str | Path = "reports") -> dict[str, str]:
    """Run every cell of ``experiment`` not yet finished; returns cell id -> run id (all cells).
    The report goes to ``<reports>/<sweep>/`` and the parent run. Raises :class:`RuntimeError`
    naming the cells that failed (the others still ran)."""
    import ray
    from ray.util.placement_group import placement_group
    from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

    uri = uri or tracking_uri()
    out = Path(reports).resolve() / experiment.name  # resolved now: Ray may change the cwd meanwhile
    out.mkdir(parents=True, exist_ok=True)
    client = prepare_store(uri)
    cells = {cell_id(c): _absolute_output(c) for c in experiment.cells()}
    mlflow_experiment = next(iter(cells.values())).mlflow_experiment  # the cells' (jobs.train's)
    for orphan in reap(client, [mlflow_experiment]):  # runs whose driver died (this sweep's resume below)
        print(f"marked FAILED: {orphan}", flush=True)
    parent = parent_run(client, mlflow_experiment, experiment.name)
    existing = child_runs(client, mlflow_experiment, parent)
    done = {cid: existing[cid][0] for cid in cells if cid in existing and existing[cid][1] == "FINISHED"}
    print(f"sweep {experiment.name}: {len(cells)} cells, {len(done)} finished before (parent run {parent})", flush=True)
    init_ray()
    remote = ray.remote(num_cpus=0)(run_cell)  # its CPUs: the placement group's bundles
    pending, groups = {}, {}
    for cid, config in cells.items():
        if cid in done:
            continue
        tags = {PARENT: parent, "sweep": experiment.name, "cell": cid}
        group = groups[cid] = placement_group(cell_bundles(config), strategy="STRICT_PACK")
        strategy = PlacementGroupSchedulingStrategy(
            group, placement_group_bundle_index=0, placement_group_capture_child_tasks=True
        )
        options = {"scheduling_strategy": strategy, "runtime_env": {"env_vars": cell_env(uri)}, "max_retries": 0}
        resume_run = existing[cid][0] if cid in existing else None
        pending[remote.options(**options).remote(config, tags, resume_run)] = cid
    try:
        failed = _wait(pending, groups, cells, done, total=len(cells), name=experiment.name)
    except KeyboardInterrupt:
        client.set_terminated(parent, status="KILLED")
        raise
    if not failed:
        for path in write_report(client, mlflow_experiment, out, sweep=experiment.name):
            client.log_artifact(parent, str(path), "report")
        print(f"report: {out}/table.md", flush=True)
    client.set_terminated(parent, status="FAILED" if failed else "FINISHED")
    _print_dashboard(uri, experiment_id(client, mlflow_experiment), [done[c] for c in cells if c in done])
    if failed:
        raise RuntimeError(f"{len(failed)} cell(s) failed: {', '.join(failed)}; run the sweep again to resume them")
    return done


def _wait(pending: dict, groups: dict, cells: dict, done: dict, *, total: int, name: str) -> list[str]:
    """Collect the cells as they finish (one line each, a progress bar); returns the failed ones."""
    import ray
    from ray.util.placement_group import remove_placement_group

    failed = []
    start = time.monotonic()
    with tqdm(total=total, initial=len(done), desc=name, unit="cell", dynamic_ncols=True) as bar:
        while pending:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            cid = pending.pop(ready)
            config = cells[cid]
            label = f"{config.method} seed {config.seed}"
            try:
                done[cid] = ray.get(ready)
                bar.write(f"done    {label:<32} run {done[cid]}  ({time.monotonic() - start:.0f} s)")
            except Exception as exc:  # a cell's own error: the others go on; its run is FAILED
                failed.append(label)
                cause = getattr(exc, "cause", None) or exc  # a RayTaskError wraps the cell's own
                bar.write(f"FAILED  {label:<32} {type(cause).__name__}: {str(cause).strip().splitlines()[-1][:300]}")
            remove_placement_group(groups[cid])
            bar.update(1)
    return failed


def _print_dashboard(uri: str, exp_id: str, run_ids: list[str]) -> None:
    """Where to look at the sweep in MLflow's UI: its runs, and its cells side by side."""
    ui, hint = ui_address(uri), serve_hint(uri)
    print(f"dashboard: {experiment_page(ui, exp_id)}" + (f"  (serve the store: {hint})" if hint else ""), flush=True)
    print(f"compare:   {compare_page(ui, exp_id, run_ids)}", flush=True)


def _absolute_output(config: TrainConfig) -> TrainConfig:
    """Checkpoint directories resolved on the driver (a Ray worker's cwd is not the driver's)."""
    return dataclasses.replace(config, output=str(Path(config.output).resolve()))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", type=Path, help="an experiment file (experiments/*.yaml)")
    experiment = load_or_exit(parser, parser.parse_args(argv).file)
    try:
        sweep(experiment)
    except RuntimeError as exc:
        parser.exit(1, f"error: {exc}\n")


if __name__ == "__main__":
    main()
