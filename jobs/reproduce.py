"""Reproduce the paper's tables: the sweeps of its experiment files, each with its report.

How to run::

    python -m jobs.reproduce --quick   # Traffic-jam's four methods, two seeds, 170,000 env steps (14-16 min)
    python -m jobs.reproduce           # the paper's four tables, three seeds each

It prints how long the trainings will take from the trainings this store has timed
(:func:`logged_rates`: each finished run logs its loop's and its other phases' seconds), and
again after each table.

Each table is a sweep (:mod:`jobs.sweep`): run it again after a stop and it goes on where it was
(finished trainings are skipped, unfinished ones resumed). The reports land in
``reports/<experiment>/`` and in each sweep's parent MLflow run.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.scenarios import get_scenario
from jobs.experiment import load_experiment
from jobs.sweep import cells_at_once, sweep
from stlmarl.local_ray import LOCAL_CPUS

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
QUICK = ("traffic_jam_quick",)
FULL = ("traffic_jam", "traffic_jam_expansion", "simple_coordination2", "simple_spread2")


@dataclass(frozen=True)
class Rate:
    """How long trainings took here, from the store: the training loop's seconds per 1,000 env
    steps, and the rest of a training (build, actors, evaluation, artifacts: the run's wall time
    but its loop), medians over ``runs`` finished runs."""

    loop_seconds_per_1000: float
    fixed_seconds: float
    runs: int


#: the newest finished runs per (scenario, method) the estimate reads
NEWEST_RUNS = 20


def logged_rates(uri: str | None = None) -> dict[tuple[str, str], Rate]:
    """``(scenario, method) -> Rate`` from the store's finished trainings that logged their phases
    (``time/loop_s`` and ``time/loop_env_steps``, :class:`jobs.train.Stopwatch`); ``(scenario,
    "*")``: over all its methods."""
    from mlflow.tracking import MlflowClient

    from stlmarl.tracking import tracking_uri

    client = MlflowClient(uri or tracking_uri())
    experiments = [e.experiment_id for e in client.search_experiments()]
    if not experiments:
        return {}
    runs = client.search_runs(
        experiments, "attributes.status = 'FINISHED' and metrics.`time/loop_s` > 0", max_results=2000,
        order_by=["attributes.start_time DESC"],
    )  # fmt: skip
    samples: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for run in runs:
        tags, metrics = run.data.tags, run.data.metrics
        steps = metrics.get("time/loop_env_steps", 0.0)
        if "scenario" not in tags or steps <= 0 or run.info.end_time is None:
            continue
        loop = metrics["time/loop_s"]
        fixed = max(0.0, (run.info.end_time - run.info.start_time) / 1000 - loop)
        for key in ((tags["scenario"], tags.get("method", "")), (tags["scenario"], "*")):
            if len(samples.setdefault(key, [])) < NEWEST_RUNS:
                samples[key].append((loop / steps * 1000, fixed))
    return {
        key: Rate(float(np.median([a for a, _ in values])), float(np.median([b for _, b in values])), len(values))
        for key, values in samples.items()
    }


def expected_hours(
    names: tuple[str, ...], rates: dict[tuple[str, str], Rate], cpus: int = LOCAL_CPUS
) -> tuple[float, list[str]]:
    """The wall time of the experiments' trainings on ``cpus`` CPUs (the local Ray's by
    default), from ``rates`` (per method, else the scenario's): each experiment's trainings
    side by side as their layout allows (:func:`jobs.sweep.cells_at_once`; the rates of
    trainings timed side by side already count the sharing), the experiments one after the
    other. Also returns the scenarios no finished training has timed yet (left out of the hours)."""
    total, unknown = 0.0, []
    for name in names:
        cells, seconds = load_experiment(EXPERIMENTS / f"{name}.yaml").cells(), 0.0
        for cell in cells:
            rate = rates.get((cell.scenario, cell.method)) or rates.get((cell.scenario, "*"))
            if rate is None:
                if cell.scenario not in unknown:
                    unknown.append(cell.scenario)
                continue
            steps = cell.env_steps or get_scenario(cell.scenario).env_steps
            seconds += steps / 1000 * rate.loop_seconds_per_1000 + rate.fixed_seconds
        total += seconds / min(len(cells), *(cells_at_once(cell, cpus) for cell in cells))
    return total / 3600, unknown


def estimate_line(names: tuple[str, ...], uri: str | None = None) -> str:
    """What ``main`` prints before it starts: the hours, from the rates the store has logged."""
    hours, unknown = expected_hours(names, logged_rates(uri))
    line = f"reproducing {', '.join(names)}: "
    if len(unknown) == len({load_experiment(EXPERIMENTS / f"{n}.yaml").scenario for n in names}):
        return line + "no finished training timed in this store yet: the estimate comes after the first"
    line += f"about {hours:.1f} h of training on this machine (from its logged trainings)"
    if unknown:
        line += f", not counting {', '.join(unknown)} (no finished training timed yet)"
    return line


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="Traffic-jam only, two seeds, a small budget")
    args = parser.parse_args(argv)
    names = QUICK if args.quick else FULL
    print(estimate_line(names), flush=True)
    for k, name in enumerate(names):
        sweep(load_experiment(EXPERIMENTS / f"{name}.yaml"))
        if k + 1 < len(names):
            print(f"left: {estimate_line(names[k + 1 :])}", flush=True)


if __name__ == "__main__":
    main()
