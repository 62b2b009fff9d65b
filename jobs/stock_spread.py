"""MADDPG against MAPPO on mpe2's stock Simple Spread (``simple_spread_v4``, N = 3, 25 steps, its
own reward; no STL, no shield), the same env-step budget and seeds: does our MADDPG learn what
MADDPG is known to learn?

How to run::

    python -m jobs.stock_spread --env-steps 300000 --seeds 0 1 2       # both algorithms
    python -m jobs.stock_spread --algorithms maddpg --env-steps 60000

Each (algorithm, seed) is one MLflow run in experiment ``simple_spread_v4`` (tags ``algorithm``,
``seed``): ``train/return`` per iteration at step = env steps (RLlib's ``episode_return_mean``:
summed over the 3 agents and 25 steps, a mean over the last 20 episodes), then ``eval/return``
(greedy) and ``eval_stochastic/return`` (sampled) over ``--eval-episodes`` held-out seeds
(``EVAL_SEED_BASE + k``, never trained on). A last run, ``comparison``, holds ``curves.png``
(every run's curve) and the random policy's return on the same held-out seeds (``eval/return``),
the floor. mpe2 ships ``simple_spread_v4``; the paper and MADDPG's authors used its ``v3``/``v2``
ancestors (same task and reward).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

EXPERIMENT = "simple_spread_v4"
ENV_NAME = "stock_simple_spread"
ALGORITHMS = ("maddpg", "mappo")


def make_stock_spread(**kwargs):
    """mpe2's ``simple_spread_v4``, 3 agents, 25 steps, discrete actions (mpe2's Discrete(5))."""
    from mpe2 import simple_spread_v4

    return simple_spread_v4.parallel_env(N=3, max_cycles=25, continuous_actions=False, **kwargs)


def algorithm_config(algorithm: str, seed: int, *, env_runners: int, envs_per_runner: int):
    """The RLlib config of ``algorithm`` on the stock task: the platform's builders with their
    defaults (MADDPG: the paper's table; MAPPO: ``PPOSettings``), RLlib's own callbacks."""
    from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env
    from stlmarl.rllib.algorithms import maddpg_config
    from stlmarl.rllib.settings import MADDPGSettings

    register_scenario_env(ENV_NAME, make_stock_spread)
    common = {
        "env": ENV_NAME,
        "env_config": {"run_seed": seed},
        "agents": list(make_stock_spread().possible_agents),
        "callbacks": None,
        "seed": seed * 1000,
        "env_runners": env_runners,
        "envs_per_runner": envs_per_runner,
    }
    if algorithm == "maddpg":
        return maddpg_config(**common, settings=MADDPGSettings())
    return mappo_config(**common, settings=PPOSettings())


def train_and_evaluate(
    algorithm: str,
    seed: int,
    env_steps: int,
    *,
    eval_episodes: int,
    runners: tuple[int, int],
    output: Path,
) -> tuple[str, list[tuple[int, float]]]:
    """One tracked run (``runners``: env runners, envs per runner); returns its run id and its
    curve ``[(env steps, train/return)]``."""
    from stlmarl.rllib.evaluation import episode_returns, load_modules
    from stlmarl.rllib.loop import training_iterations
    from stlmarl.tracking import start_run

    config = algorithm_config(algorithm, seed, env_runners=runners[0], envs_per_runner=runners[1])
    curve: list[tuple[int, float]] = []
    params = {"algorithm": algorithm, "seed": seed, "env_steps": env_steps, "eval_episodes": eval_episodes}
    with start_run(
        EXPERIMENT, f"{algorithm}__{seed}", params=params, tags={"algorithm": algorithm, "seed": str(seed)}
    ) as run:
        algo = config.build_algo()
        steps, start = 0, time.perf_counter()
        try:
            for it in training_iterations(algo, env_steps=env_steps):
                steps = it.env_steps
                run.log_metrics(it.metrics, step=steps)
                if np.isfinite(it.metrics.get("train/return", np.nan)):
                    curve.append((steps, it.metrics["train/return"]))
            checkpoint = output / f"{algorithm}__{seed}"
            algo.save_to_path(str(checkpoint.resolve()))
        finally:
            algo.stop()
        seconds = time.perf_counter() - start
        modules = load_modules(checkpoint)
        greedy = episode_returns(modules, make_stock_spread, episodes=eval_episodes)
        sampled = episode_returns(modules, make_stock_spread, episodes=eval_episodes, stochastic=True)
        run.log_metrics(
            {"eval/return": greedy.mean(), "eval_stochastic/return": sampled.mean(), "time/train_s": seconds},
            step=steps,
        )
        print(
            f"{algorithm} seed {seed}: {steps} env steps in {seconds:.0f} s; last train/return "
            f"{curve[-1][1] if curve else float('nan'):.1f}; eval/return greedy {greedy.mean():.1f} "
            f"(sampled {sampled.mean():.1f}) over {eval_episodes} held-out episodes",
            flush=True,
        )
    return run.run_id, curve


def plot_curves(curves: dict[tuple[str, int], list[tuple[int, float]]], path: Path, floor: float) -> Path:
    """Every run's ``train/return`` against env steps, one colour per algorithm, the random
    policy's held-out return as a dashed line."""
    from stlmarl.plots import Curve, curve_panels

    colours = dict(zip(ALGORITHMS, ("tab:red", "tab:blue"), strict=True))
    lines = [
        Curve(*zip(*points, strict=True), f"{algorithm}, seed {seed}", colours.get(algorithm))
        for (algorithm, seed), points in sorted(curves.items())
        if points
    ]
    title = "mpe2 simple_spread_v4: episode return (3 agents, 25 steps)"
    return curve_panels([(title, lines)], path, columns=1, hlines=[(floor, "random policy (held-out)")])


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.stock_spread", description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--env-steps", type=int, default=300_000)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--env-runners", type=int, default=2)
    parser.add_argument("--envs-per-runner", type=int, default=8)
    parser.add_argument("--output", default="runs")
    args = parser.parse_args(argv)
    if args.env_steps < 1 or args.eval_episodes < 1:
        parser.error("--env-steps and --eval-episodes must be positive")
    import tempfile

    from jobs.train import init_ray
    from stlmarl.rllib.evaluation import episode_returns, random_policy
    from stlmarl.tracking import start_run

    init_ray()
    output = Path(args.output) / EXPERIMENT
    output.mkdir(parents=True, exist_ok=True)
    curves = {}
    for algorithm in args.algorithms:
        for seed in args.seeds:
            _, curves[algorithm, seed] = train_and_evaluate(
                algorithm,
                seed,
                args.env_steps,
                eval_episodes=args.eval_episodes,
                runners=(args.env_runners, args.envs_per_runner),
                output=output,
            )
    floor = episode_returns(random_policy(5), make_stock_spread, episodes=args.eval_episodes).mean()
    print(f"random policy: eval/return {floor:.1f} over {args.eval_episodes} held-out episodes")
    with start_run(EXPERIMENT, "comparison", params={"env_steps": args.env_steps}, tags={"algorithm": "random"}) as run:
        run.log_metrics({"eval/return": floor}, step=0)
        with tempfile.TemporaryDirectory() as tmp:
            run.log_artifact(plot_curves(curves, Path(tmp) / "curves.png", floor))


if __name__ == "__main__":
    main()
