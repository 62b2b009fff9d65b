"""What the critic and the advantages do while a run learns: its checkpoints, re-run and split.

How to run (in the directory the runs were trained from: their checkpoints are under ``runs/``)::

    python -m jobs.advantage_probe --run-id <MLflow run id> [--run-id ...] --until 50000
    python -m jobs.advantage_probe --experiment traffic_jam --sweep traffic_jam_ablations --until 50000

For each checkpoint a run saved (``jobs.train --checkpoint-every``) up to ``--until`` env steps,
``--episodes`` episodes are sampled as the env runners sample (actions drawn from the policy,
the shield as trained, seeds ``PROBE_SEED_BASE + k``: neither training's nor evaluation's). The
run's critic values every agent-step, and with the run's gamma and lambda the GAE advantages are
split into what each reward term carries and what the critic's values do
(:mod:`stlmarl.advantages`): an STL reward by its formulas and its bias, the hand reward as one
term. Over an agent's own episode, whole (RLlib's learner cuts episodes into chunks of
``rollout_fragment_length`` steps and bootstraps at the cuts: the same advantages up to the
chunk ends). Per checkpoint it reports:

- ``value_mean``, ``target_mean``: the critic's values and its GAE targets (the lambda-returns);
- ``value_error``: the root-mean-square of target - value; ``explained_variance``;
- ``advantage_std``: the advantages' spread before PPO standardizes them;
- ``share/<term>``, ``share/critic``: each part's share of the advantages' variance, and for an
  STL reward ``share/task`` and ``share/safety`` (the sums over the spec's task / safety formulas).

They are logged into each run as ``probe/<key>`` at the checkpoint's env steps, the table as the
artifact ``probe/advantages.csv``; the command prints the mean over the seeds of each method.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.scenarios import get_scenario
from jobs.run_config import CONFIG_ARTIFACT, TrainConfig, read_config
from stlmarl.advantages import advantage_parts, explained_variance, variance_shares
from stlmarl.stl import load_spec
from stlmarl.stl.reward import payment_terms

#: the probe's episode seeds: ``PROBE_SEED_BASE + k`` (evaluation's are ``2**31 + k``)
PROBE_SEED_BASE = 2**30
HAND_REWARD = "hand_reward"
#: the training reward's difference from the agent's own STL reward (team share, difference credit)
TEAM_TERM = "team_or_credit"
COLUMNS = ("value_mean", "target_mean", "value_error", "explained_variance", "advantage_std")


def record_episodes(checkpoint: str | Path, config: TrainConfig, *, episodes: int, seed_base: int = PROBE_SEED_BASE):
    """Sample ``episodes`` episodes of ``checkpoint``'s policy; returns one ``(terms, values)`` per
    agent-episode: the training reward's terms (name -> ``[T]``) and the critic's ``[T + 1]``."""
    from stlmarl.metrics import EpisodeScore
    from stlmarl.rllib.env import ParallelEnvAdapter
    from stlmarl.rllib.evaluation import ModulePolicy, acting_observations, critic_values, load_modules
    from stlmarl.shield import Shield

    scenario, spec = get_scenario(config.scenario), load_spec(config.spec_file)
    modules = load_modules(checkpoint)
    policy = ModulePolicy(modules, rng=np.random.default_rng(seed_base))
    out = []
    for k in range(episodes):
        env = ParallelEnvAdapter(scenario.make_env(**config.env_kwargs))
        shields = [Shield(spec, env.env.scenario_model())] if config.shield else None
        observations, infos = env.reset(seed=seed_base + k)
        score = EpisodeScore(spec, env.possible_agents, record_robustness=True)
        score.start(infos)
        seen: dict[str, list] = defaultdict(list)  # each agent's observations, its last one's after its last step
        hand: dict[str, list[float]] = defaultdict(list)
        trained: dict[str, list[float]] = defaultdict(list)
        terminated: dict[str, bool] = {}
        while env.agents:
            agents = list(env.agents)
            ((acting, _, _),) = acting_observations(shields, [env], [observations])
            for a in agents:
                seen[a].append(observations[a])
            observations, rewards, terminations, truncations, infos = env.step(policy(acting))
            ended = [a for a in infos if terminations.get(a) or truncations.get(a)]
            for agent, reward in score.step(infos, ended).items():
                trained[agent].append(reward)
            for a in agents:
                hand[a].append(float(rewards[a]))
            for a in ended:
                seen[a].append(observations[a])
                terminated[a] = bool(terminations.get(a))
        env.close()
        for i, agent in enumerate(env.possible_agents):
            values = critic_values(modules, agent, seen[agent])
            if terminated[agent]:
                values[-1] = 0.0  # nothing after a terminal step
            terms = _terms(spec, config, score.robustness_history, i, hand=hand[agent], trained=trained[agent])
            out.append((terms, values))
    return out


def _terms(spec, config: TrainConfig, history, row: int, *, hand: list[float], trained: list[float]):
    """The terms of the reward agent ``row`` was trained on (see :func:`record_episodes`)."""
    if config.reward != "stl":
        return {HAND_REWARD: np.asarray(hand)}
    rho = {name: np.array([step[name][row] for step in history]) for name in history[0]}
    present = ~np.isnan(next(iter(rho.values())))
    terms = payment_terms(spec, {name: r[present] for name, r in rho.items()})
    rest = np.asarray(trained) - sum(terms.values())
    if np.abs(rest).max() > 1e-9:  # team share or difference credit
        terms[TEAM_TERM] = rest
    return terms


def probe(records, spec, gamma: float, lambda_: float) -> dict[str, float]:
    """The measures of the module doc over ``records`` (:func:`record_episodes`)."""
    parts: dict[str, list[np.ndarray]] = defaultdict(list)
    values, targets = [], []
    for terms, v in records:
        split = advantage_parts(terms, v, gamma, lambda_)
        advantage = sum(split.values())
        for name, part in split.items():
            parts[name].append(part)
        values.append(v[:-1])
        targets.append(advantage + v[:-1])
    pooled = {name: np.concatenate(p) for name, p in parts.items()}
    value, target = np.concatenate(values), np.concatenate(targets)
    advantage = target - value
    result = {
        "value_mean": float(value.mean()),
        "target_mean": float(target.mean()),
        "value_error": float(np.sqrt(np.mean(advantage**2))),
        "explained_variance": explained_variance(target, value),
        "advantage_std": float(advantage.std()),
    }
    shares = variance_shares(pooled)
    result.update({f"share/{name}": share for name, share in shares.items()})
    if HAND_REWARD not in shares:
        for role, formulas in (("task", spec.task), ("safety", spec.safety)):
            result[f"share/{role}"] = sum(shares[f.name] for f in formulas)
    return result


def probe_run(client, run_id: str, *, until: int, episodes: int, runs_dir: Path | None = None) -> list[dict]:
    """Probe every checkpoint of MLflow run ``run_id`` up to ``until`` env steps; log into the run."""
    from stlmarl.tracking import TrackedRun

    run = client.get_run(run_id)
    with tempfile.TemporaryDirectory() as tmp:
        config = read_config(client.download_artifacts(run_id, CONFIG_ARTIFACT, tmp))
    folder = (runs_dir or Path(config.output)) / run.info.run_name
    checkpoints = sorted(folder.glob("checkpoint_[0-9]*"))
    if not checkpoints:
        raise SystemExit(
            f"run {run_id}: no checkpoints in {folder} (run this where the run was trained, or give --runs-dir)"
        )
    # checkpoint_<n> is saved after iteration n: its env steps are the n-th iteration's
    steps = sorted(int(p.step) for p in client.get_metric_history(run_id, "time/iteration_s"))
    spec = load_spec(config.spec_file)
    settings = config.algorithm_settings()
    rows = []
    for checkpoint in checkpoints:
        iteration = int(checkpoint.name.rsplit("_", 1)[1])
        if iteration > len(steps) or steps[iteration - 1] > until:
            continue
        records = record_episodes(checkpoint, config, episodes=episodes)
        row = {"env_steps": steps[iteration - 1], **probe(records, spec, settings.gamma, settings.lambda_)}
        rows.append(row)
    tracked = TrackedRun(client, run_id)
    for row in rows:
        tracked.log_metrics({f"probe/{k}": v for k, v in row.items() if k != "env_steps"}, step=row["env_steps"])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "advantages.csv"
        keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "env_steps", k))
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)
        tracked.log_artifact(path, "probe")
    return rows


def summary(results: dict[str, list[list[dict]]]) -> str:
    """A markdown table: per method and probe point (by checkpoint order), the mean over its seeds."""
    keys = sorted(
        {k for runs in results.values() for rows in runs for row in rows for k in row if k.startswith("share/")}
    )
    header = ["method", "env steps", *COLUMNS, *keys]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for method, runs in results.items():
        for point in range(min(len(rows) for rows in runs)):
            rows = [r[point] for r in runs]

            def mean(key: str, rows: Sequence[dict] = rows) -> str:
                values = [r[key] for r in rows if key in r]
                return f"{np.mean(values):.3g}" if values else ""

            steps = int(np.mean([r["env_steps"] for r in rows]))
            lines.append("| " + " | ".join([method, f"{steps:,}", *(mean(k) for k in (*COLUMNS, *keys))]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.advantage_probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("--run-id", action="append", default=[], help="an MLflow run made by jobs.train (repeatable)")
    parser.add_argument("--experiment", help="with --sweep: the MLflow experiment (the scenario's name)")
    parser.add_argument("--sweep", help="probe every finished run of this sweep (its tag)")
    parser.add_argument("--until", type=int, default=50_000, help="the last env steps to probe (default %(default)s)")
    parser.add_argument("--episodes", type=int, default=8, help="episodes per checkpoint (default %(default)s)")
    parser.add_argument("--runs-dir", type=Path, help="where the runs' checkpoints are (default: each run's output)")
    args = parser.parse_args(argv)
    if bool(args.run_id) == bool(args.sweep):
        parser.error("give --run-id (one or more) or --sweep with --experiment")
    if args.sweep and not args.experiment:
        parser.error("--sweep needs --experiment")
    if args.until <= 0 or args.episodes <= 0:
        parser.error("--until and --episodes must be > 0")
    from stlmarl.tracking import open_store

    client = open_store()
    run_ids: list[str] = list(args.run_id)
    if args.sweep:
        found = client.get_experiment_by_name(args.experiment)
        if found is None:
            parser.error(f"--experiment: no MLflow experiment {args.experiment!r}")
        query = f"attributes.status = 'FINISHED' and tags.sweep = '{args.sweep}'"
        run_ids = [r.info.run_id for r in client.search_runs([found.experiment_id], filter_string=query)]
        if not run_ids:
            parser.error(f"--sweep: no finished run of sweep {args.sweep!r} in experiment {args.experiment!r}")
    results: dict[str, list[list[dict[str, Any]]]] = defaultdict(list)
    for run_id in run_ids:
        method = client.get_run(run_id).data.tags.get("method", run_id)
        rows = probe_run(client, run_id, until=args.until, episodes=args.episodes, runs_dir=args.runs_dir)
        results[method].append(rows)
        print(f"probed {method} ({run_id}): {len(rows)} checkpoints", flush=True)
    print(summary(dict(sorted(results.items()))))


if __name__ == "__main__":
    main()
