"""Mark FAILED the RUNNING runs whose driver is gone (killed, its node lost), and say how to
continue each (:mod:`stlmarl.tracking.reap`; every sweep does this at its start).

How to run::

    python -m jobs.reap                          # every experiment of the store
    python -m jobs.reap --experiment traffic_jam
"""

from __future__ import annotations

import argparse

from mlflow import MlflowClient


def reap_orphans(client: MlflowClient, experiment: str | None) -> list:
    """Mark FAILED the runs of ``experiment`` (None: of every experiment) whose driver is gone,
    and print each with how to continue it; returns them."""
    from stlmarl.tracking import reap

    orphans = reap(client, [experiment] if experiment else None)
    for orphan in orphans:
        print(f"marked FAILED: {orphan}")
        print(f"  continue it: python -m jobs.train --resume {orphan.run_id}")
    print(f"{len(orphans)} run(s) marked FAILED", flush=True)
    return orphans


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.reap", description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", help="only this MLflow experiment's runs (default: every experiment's)")
    args = parser.parse_args(argv)
    from stlmarl.tracking import StoreUnavailableError, open_store

    try:
        client = open_store()
    except StoreUnavailableError as exc:
        parser.error(str(exc))
    reap_orphans(client, args.experiment)


if __name__ == "__main__":
    main()
