"""Evaluate a trained policy: greedy and sampled episodes on held-out seeds, metrics and figures to MLflow.

How to run::

    python -m jobs.evaluate --run-id <MLflow run id> [--episodes 10]
    python -m jobs.evaluate --checkpoint runs/<run>/checkpoint_final --scenario traffic_jam --shield on

With ``--run-id`` the checkpoint, scenario and shield setting come from that run (its
``checkpoint`` and ``config.yaml`` artifacts) and the results are logged to it: ``eval/...``
metrics of the greedy policy (the most likely allowed action; the names of :mod:`stlmarl.metrics`,
means over the episodes), ``eval_stochastic/...`` of the sampled one (as the env runners act
while training; same seeds), ``eval/episode.gif`` and ``eval/robustness.png`` (every agent's
robustness of every formula per step of the greedy episode 0).
With ``--checkpoint`` the metrics are printed only. Evaluation runs in this process, no Ray.

A checkpoint is a pickle: loading one runs the code inside it. ``--checkpoint`` therefore takes a
directory under ``runs/`` (where ``jobs.train`` writes them) or under the MLflow store's artifacts
(``mlartifacts/`` beside an SQLite store), and anything else only with ``--trust-checkpoint``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from envs.scenarios import SCENARIOS, ScenarioError, get_scenario, scenario_metrics
from jobs.run_config import CONFIG_ARTIFACT, read_config
from stlmarl.stl import load_spec

# torch, RLlib and MLflow load where they are used, after the command line is checked
if TYPE_CHECKING:
    from stlmarl.rllib.evaluation import Evaluation
    from stlmarl.tracking import TrackedRun

#: where checkpoints come from without --trust-checkpoint: jobs.train's default output (relative to
#: the working directory) and the artifacts beside an SQLite store
TRUSTED_OUTPUT = "runs"

MODES = {"eval": False, "eval_stochastic": True}  # metric prefix -> actions sampled (else greedy)


def run_evaluation(
    checkpoint: str | Path,
    scenario_name: str,
    *,
    shield: bool,
    episodes: int,
    env_config: dict,
    stochastic: bool = False,
) -> Evaluation:
    """Evaluate ``checkpoint`` on ``scenario_name`` (greedy, or sampled actions with
    ``stochastic``): an :class:`stlmarl.rllib.evaluation.Evaluation`. The greedy one records its
    first episode (frames and robustness). ``env_config["spec"]``, a user's STL spec file, scores
    and shields it (default: the scenario's)."""
    from stlmarl.rllib.evaluation import evaluate, load_modules

    scenario = get_scenario(scenario_name)
    spec = load_spec(env_config.get("spec") or scenario.spec_path)

    def make_env(**extra):
        return scenario.make_env(**{**env_config, **extra})

    return evaluate(
        load_modules(checkpoint),
        make_env,
        spec,
        shield_spec=spec if shield else None,
        episodes=episodes,
        stochastic=stochastic,
        record_episode=None if stochastic else 0,
        flags=scenario.flags,
    )


def run_evaluations(
    checkpoint: str | Path, scenario_name: str, *, shield: bool, episodes: int, env_config: dict
) -> dict[str, Evaluation]:
    """:func:`run_evaluation` in each of :data:`MODES`, by metric prefix (greedy ``eval``,
    sampled ``eval_stochastic``), on the same held-out seeds."""
    return {
        prefix: run_evaluation(
            checkpoint, scenario_name, shield=shield, episodes=episodes, env_config=env_config, stochastic=stochastic
        )
        for prefix, stochastic in MODES.items()
    }


def log_evaluation(
    run: TrackedRun, evaluation: Evaluation, *, step: int, fps: float, prefix: str = "eval"
) -> dict[str, float]:
    """``<prefix>/...`` metrics into a :class:`stlmarl.tracking.TrackedRun`, and for a recorded
    episode ``eval/episode.gif`` and ``eval/robustness.png``."""
    from stlmarl.plots import robustness_figure
    from stlmarl.rllib.evaluation import save_gif

    metrics = {f"{prefix}/{k}": v for k, v in evaluation.metrics().items()}
    run.log_metrics(metrics, step=step)
    with tempfile.TemporaryDirectory() as tmp:
        if evaluation.frames:
            run.log_artifact(save_gif(evaluation.frames, Path(tmp) / "episode.gif", fps), "eval")
        if evaluation.robustness:
            figure = robustness_figure(
                evaluation.robustness, evaluation.agents, Path(tmp) / "robustness.png", "greedy episode 0"
            )
            run.log_artifact(figure, "eval")
    return metrics


def evaluate_run_checkpoint(run: TrackedRun, checkpoint: Path, config: Any, *, step: int) -> dict[str, float]:
    """The end of :func:`jobs.train.train`: evaluate its final checkpoint into its run, greedy
    (``eval/...``) and sampled (``eval_stochastic/...``) on the same held-out seeds."""
    evaluations = run_evaluations(
        checkpoint, config.scenario, shield=config.shield, episodes=config.eval_episodes, env_config=config.env_kwargs
    )
    metrics = {}
    for prefix, evaluation in evaluations.items():
        metrics.update(log_evaluation(run, evaluation, step=step, fps=5.0, prefix=prefix))
    print(_summary(metrics, config.scenario), flush=True)
    return metrics


#: the evaluation metrics every scenario's summary line shows; a scenario's own follow them
SUMMARY_KEYS = (
    "stl_return_horizon",
    "stl_return",
    "safety_rate",
    "task_satisfaction",
    "safety_satisfaction",
    "collisions",
    "shield/interventions",
)


def _summary(metrics: dict[str, float], scenario: str) -> str:
    keys = (*SUMMARY_KEYS, *(m.name for m in scenario_metrics(scenario)))
    lines = []
    for prefix, stochastic in MODES.items():
        shown = [f"{k} {metrics[f'{prefix}/{k}']:.2f}" for k in keys if f"{prefix}/{k}" in metrics]
        if shown:
            lines.append(f"evaluation ({'sampled' if stochastic else 'greedy'}): " + "  ".join(shown))
    return "\n".join(lines)


def trusted_roots(uri: str) -> list[Path]:
    """The folders a checkpoint may come from without ``--trust-checkpoint``."""
    from stlmarl.tracking import artifact_root

    artifacts = artifact_root(uri)
    return [Path(TRUSTED_OUTPUT).resolve(), *([artifacts] if artifacts is not None else [])]


def check_checkpoint(parser: argparse.ArgumentParser, checkpoint: Path, *, trust: bool) -> None:
    """Exit 2 (argparse's way) for a folder that is not an algorithm checkpoint, or one from
    outside :func:`trusted_roots` unless ``trust``: loading it would run its pickled code."""
    from stlmarl.rllib.evaluation import module_path
    from stlmarl.tracking import tracking_uri

    try:
        module_path(checkpoint)
    except FileNotFoundError as exc:
        parser.error(f"--checkpoint: {exc}")
    roots = trusted_roots(tracking_uri())
    if not trust and not any(checkpoint.resolve().is_relative_to(root) for root in roots):
        shown = ", ".join(str(r) for r in roots)
        parser.error(
            f"--checkpoint {checkpoint} is outside {shown}: a checkpoint is a pickle and loading it runs "
            "the code inside; pass --trust-checkpoint if you trust where it came from"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.evaluate", description=__doc__.split("\n\n")[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--run-id", help="an MLflow run made by jobs.train")
    source.add_argument("--checkpoint", type=Path, help="an algorithm checkpoint directory")
    parser.add_argument(
        "--scenario", help=f"with --checkpoint: {', '.join(sorted(SCENARIOS))} or module:attribute (your own)"
    )
    parser.add_argument("--shield", choices=["on", "off"], default="on", help="with --checkpoint")
    parser.add_argument("--spec", metavar="PATH", help="with --checkpoint: the STL spec file it was trained on")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument(
        "--trust-checkpoint", action="store_true", help="load a --checkpoint from outside runs/ and the MLflow store"
    )
    args = parser.parse_args(argv)
    if args.checkpoint is not None:
        if args.scenario is None:
            parser.error("--checkpoint needs --scenario")
        try:
            get_scenario(args.scenario)
        except ScenarioError as exc:
            parser.error(f"--scenario: {exc}")
        check_checkpoint(parser, args.checkpoint, trust=args.trust_checkpoint)
        env_config = {"spec": args.spec} if args.spec else {}
        evaluations = run_evaluations(
            args.checkpoint, args.scenario, shield=args.shield == "on", episodes=args.episodes, env_config=env_config
        )
        print(_summary({f"{p}/{k}": v for p, e in evaluations.items() for k, v in e.metrics().items()}, args.scenario))
        return

    from mlflow.exceptions import MlflowException

    from stlmarl.tracking import StoreUnavailableError, TrackedRun, open_store

    try:
        client = open_store()
    except StoreUnavailableError as exc:
        parser.error(str(exc))
    try:
        run = client.get_run(args.run_id)
    except MlflowException as exc:
        parser.error(f"--run-id {args.run_id}: {str(exc).splitlines()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        config = read_config(client.download_artifacts(args.run_id, CONFIG_ARTIFACT, tmp))
        checkpoint = client.download_artifacts(args.run_id, "checkpoint", tmp)
        step = int(max((m.step for m in client.get_metric_history(args.run_id, "train/stl_return")), default=0))
        env_config = dict(config.env_config)
        if config.spec:  # a user's spec: the copy logged with the run (the file may be gone)
            spec_dir = Path(client.download_artifacts(args.run_id, "spec", tmp))
            env_config["spec"] = str(spec_dir / Path(config.spec).name)
        evaluations = run_evaluations(
            checkpoint, config.scenario, shield=config.shield, episodes=args.episodes, env_config=env_config
        )
        tracked = TrackedRun(client, run.info.run_id)
        metrics = {}
        for prefix, evaluation in evaluations.items():
            metrics.update(log_evaluation(tracked, evaluation, step=step, fps=5.0, prefix=prefix))
    print(_summary(metrics, config.scenario))


if __name__ == "__main__":
    main()
