"""Evaluate a trained policy: greedy episodes on held-out seeds, metrics and a GIF to MLflow.

How to run::

    python -m jobs.evaluate --run-id <MLflow run id> [--episodes 10]
    python -m jobs.evaluate --checkpoint runs/<run>/checkpoint_final --scenario traffic_jam --shield on

With ``--run-id`` the checkpoint, scenario and shield setting come from that run (its
``checkpoint`` and ``config.yaml`` artifacts) and the results are logged to it: ``eval/...``
metrics (the names of :mod:`stlmarl.metrics`, means over the episodes) and ``eval/episode.gif``.
With ``--checkpoint`` the metrics are printed only. Evaluation runs in this process, no Ray.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import yaml

from envs.scenarios import SCENARIOS, get_scenario
from stlmarl.rllib.evaluation import Evaluation, evaluate, load_modules, save_gif
from stlmarl.stl import load_spec
from stlmarl.tracking import TrackedRun, prepare_store


def run_evaluation(
    checkpoint: str | Path, scenario_name: str, *, shield: bool, episodes: int, env_config: dict
) -> Evaluation:
    """Evaluate ``checkpoint`` on ``scenario_name``: an :class:`stlmarl.rllib.evaluation.Evaluation`."""
    scenario = get_scenario(scenario_name)
    spec = load_spec(scenario.spec_path)

    def make_env(**extra):
        return scenario.make_env(**{**env_config, **extra})

    return evaluate(load_modules(checkpoint), make_env, spec, shield_spec=spec if shield else None, episodes=episodes)


def log_evaluation(run: TrackedRun, evaluation: Evaluation, *, step: int, fps: float) -> dict[str, float]:
    """``eval/...`` metrics and the GIF into a :class:`stlmarl.tracking.TrackedRun`."""
    metrics = {f"eval/{k}": v for k, v in evaluation.metrics().items()}
    run.log_metrics(metrics, step=step)
    if evaluation.frames:
        with tempfile.TemporaryDirectory() as tmp:
            run.log_artifact(save_gif(evaluation.frames, Path(tmp) / "episode.gif", fps), "eval")
    return metrics


def evaluate_run_checkpoint(run: TrackedRun, checkpoint: Path, config: Any, *, step: int) -> dict[str, float]:
    """The end of :func:`jobs.train.train`: evaluate its final checkpoint into its run."""
    evaluation = run_evaluation(
        checkpoint, config.scenario, shield=config.shield, episodes=config.eval_episodes, env_config=config.env_config
    )
    metrics = log_evaluation(run, evaluation, step=step, fps=5.0)
    print(_summary(metrics), flush=True)
    return metrics


def _summary(metrics: dict[str, float]) -> str:
    keys = ("eval/stl_return", "eval/safety_rate", "eval/collisions", "eval/arrivals", "eval/shield/interventions")
    return "evaluation: " + "  ".join(f"{k.removeprefix('eval/')} {metrics[k]:.2f}" for k in keys if k in metrics)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.evaluate", description=__doc__.split("\n\n")[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--run-id", help="an MLflow run made by jobs.train")
    source.add_argument("--checkpoint", type=Path, help="an algorithm checkpoint directory")
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), help="with --checkpoint")
    parser.add_argument("--shield", choices=["on", "off"], default="on", help="with --checkpoint")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args(argv)
    if args.checkpoint is not None:
        if args.scenario is None:
            parser.error("--checkpoint needs --scenario")
        evaluation = run_evaluation(
            args.checkpoint, args.scenario, shield=args.shield == "on", episodes=args.episodes, env_config={}
        )
        print(_summary({f"eval/{k}": v for k, v in evaluation.metrics().items()}))
        return

    client = prepare_store()
    run = client.get_run(args.run_id)  # raises a clear MLflow error for an unknown id
    with tempfile.TemporaryDirectory() as tmp:
        config = yaml.safe_load(Path(client.download_artifacts(args.run_id, "config.yaml", tmp)).read_text())
        checkpoint = client.download_artifacts(args.run_id, "checkpoint", tmp)
        evaluation = run_evaluation(
            checkpoint,
            config["scenario"],
            shield=bool(config["shield"]),
            episodes=args.episodes,
            env_config=config.get("env_config") or {},
        )
    step = int(max((m.step for m in client.get_metric_history(args.run_id, "train/stl_return")), default=0))
    metrics = log_evaluation(TrackedRun(client, run.info.run_id), evaluation, step=step, fps=5.0)
    print(_summary(metrics))


if __name__ == "__main__":
    main()
