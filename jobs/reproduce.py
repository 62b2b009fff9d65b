"""Reproduce the paper's tables: the sweeps of its experiment files, each with its report.

How to run::

    python -m jobs.reproduce --quick   # Traffic-jam's four methods, two seeds, 20,000 env steps (~13 min)
    python -m jobs.reproduce           # the paper's four tables, three seeds each (about 22 h on 2 cores)

Each table is a sweep (:mod:`jobs.sweep`): run it again after a stop and it goes on where it was
(finished trainings are skipped, unfinished ones resumed). The reports land in
``reports/<experiment>/`` and in each sweep's parent MLflow run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jobs.experiment import load_experiment
from jobs.sweep import sweep

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
QUICK = ("traffic_jam_quick",)
FULL = ("traffic_jam", "traffic_jam_expansion", "simple_coordination2", "simple_spread2")
#: wall time per 1,000 env steps of one training on 2 cores, as measured with jobs.train here (the
#: machines' speed varies up to 5x): Traffic-jam 2 s, Expansion 6 s, the MPE tasks 1.4 s; and per
#: training its start (Ray actors) and evaluation, about a minute
SECONDS_PER_1000_STEPS = {"traffic_jam": 2.0, "traffic_jam_expansion": 6.0}
DEFAULT_SECONDS_PER_1000_STEPS = 1.4
SECONDS_PER_TRAINING = 60.0


def expected_hours(names: tuple[str, ...]) -> float:
    """A rough wall time of the trainings (one at a time, as on 2 cores)."""
    total = 0.0
    for name in names:
        experiment = load_experiment(EXPERIMENTS / f"{name}.yaml")
        rate = SECONDS_PER_1000_STEPS.get(experiment.scenario, DEFAULT_SECONDS_PER_1000_STEPS)
        cells = experiment.cells()
        total += sum(c.env_steps for c in cells) / 1000 * rate + SECONDS_PER_TRAINING * len(cells)
    return total / 3600


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="Traffic-jam only, two seeds, a small budget")
    args = parser.parse_args(argv)
    names = QUICK if args.quick else FULL
    print(f"reproducing {', '.join(names)}: about {expected_hours(names):.1f} h of training on 2 cores", flush=True)
    for name in names:
        sweep(load_experiment(EXPERIMENTS / f"{name}.yaml"))


if __name__ == "__main__":
    main()
