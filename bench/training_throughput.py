"""Env steps per second of the whole MAPPO training loop: the batched sampler against RLlib's
env runner (``--compare sampler``, :mod:`bench.sampler_speed`), on Traffic-jam's compiled backend
against its highway-env backend, with the STL reward and the shield against the same PPO
without them, MAPPO against MAA2C, and the MLP module against the GRU one, side by side in one
run.

How to run:  .venv/bin/python -m bench.training_throughput [--iterations 6] [--batch 1024] [--compare all]

(Traffic-jam, but for ``--compare maddpg``.)

``--compare algorithms``: ours (STL reward + shield, compiled backend) on MAPPO and on MAA2C,
same module, batch and env runners, alternating iterations: env steps/s and the learner's
update time per iteration (timed around ``learner_group.update``); target MAA2C's at most half
of MAPPO's (one gradient step instead of epochs x minibatches).

``--compare models``: ours on MAPPO with the MLP module and with the GRU one
(``stlmarl.rllib.MODELS``), same batch and env runners, alternating iterations: env steps/s and
learner time per iteration; target GRU >= 60% of the MLP's env steps/s.

``--compare maddpg``: ours (STL reward + shield) on Simple Coordination II with MAPPO and with
MADDPG, one env runner each, the same env steps per iteration (MADDPG: one update of 1024 rows per
agent every 100 env steps, from the first iteration on), alternating iterations: env steps/s,
learner updates/s (``learner_group.update`` calls per second spent in them: MADDPG's is one
gradient step of actor and critic, MAPPO's its epochs over the batch) and learner seconds per
1000 env steps.

``--compare backends``: ours (STL reward + shield) on ``backend="compiled"`` and on
``backend="highway"``, same PPO settings, alternating iterations; target compiled >= 2.5x. Then
where an iteration's time goes (RLlib's timers of the last iteration), the compiled iteration
split into its parts (learner, env step, shield connector, STL callback, RLlib's loop) and the
ceiling of the ratio: what a free simulator would give. ``--compare overhead``:

Both algorithms are the same RLlib PPO with the same MaskedActorCritic module, env adapter, env
runners (1 each, with jobs.train's default envs per runner) and batch; "ours" adds the STL reward callback (reward
rewritten every step, episode metrics) and the shield connector (an action mask per step),
"plain" trains on the env's reward with no mask. Iterations alternate between the two after one
warm-up iteration each, and are timed here around ``algo.train()`` (RLlib's ``timers`` are
smoothed averages). Prints env and agent steps/s of each and the overhead of ours per env step
and per agent step (without the shield agents crash and leave early, so the two differ), then
the time spent inside our two pieces alone (timed around them on a local env runner) as a share
of plain PPO's time per env step. Target: <= 25%.
"""

from __future__ import annotations

import argparse

import ray
from ray.rllib.callbacks.callbacks import RLlibCallback

from bench.timing import LEARNER_CALLS, LEARNER_SECONDS, add_time, timed_rounds
from callbacks.stl import stl_callbacks
from envs.scenarios import get_scenario
from jobs.run_config import TrainConfig
from stlmarl.local_ray import start_local_ray
from stlmarl.rllib import MODELS, PPOSettings, mappo_config, register_scenario_env
from stlmarl.rllib.algorithms import maddpg_config
from stlmarl.rllib.settings import MADDPGSettings

ENV = "traffic_jam_bench"
MPE_ENV = "simple_coordination2_bench"


def bench_config(
    *,
    ours: bool,
    batch: int,
    envs_per_runner: int,
    env_runners: int = 1,
    run_seed: int = 0,
    backend: str = "compiled",
    algorithm: str = "mappo",
    model: str = "mlp",
):
    """The config of one variant: ours (STL reward + shield) or plain, on one Traffic-jam
    backend, MAPPO or MAA2C, with the MLP or the GRU module."""
    scenario = get_scenario("traffic_jam")
    register_scenario_env(ENV, scenario.make_env)
    return mappo_config(
        env=ENV,
        env_config={"run_seed": run_seed, "backend": backend},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=stl_callbacks(scenario.spec_path, reward="stl") if ours else RLlibCallback,
        shield_spec=scenario.spec_path if ours else None,
        env_runners=env_runners,
        envs_per_runner=envs_per_runner,
        settings=PPOSettings(train_batch_size=batch, minibatch_size=256, num_epochs=5, model=dict(MODELS[model])),
        algorithm=algorithm,
    )


def mpe_config(algorithm: str, *, batch: int, envs_per_runner: int):
    """Ours (STL reward + shield) on Simple Coordination II, MAPPO or MADDPG, one env runner;
    ``batch`` env steps per iteration for both."""
    scenario = get_scenario("simple_coordination2")
    register_scenario_env(MPE_ENV, scenario.make_env)
    common = {
        "env": MPE_ENV,
        "env_config": {"run_seed": 0},
        "agents": [f"agent_{i}" for i in range(3)],
        "callbacks": stl_callbacks(scenario.spec_path, reward="stl"),
        "shield_spec": scenario.spec_path,
        "env_runners": 1,
        "envs_per_runner": envs_per_runner,
    }
    if algorithm == "maddpg":
        fragment = max(1, batch // envs_per_runner)
        return maddpg_config(**common, settings=MADDPGSettings(learning_starts=0, rollout_fragment_length=fragment))
    return mappo_config(**common, settings=PPOSettings(train_batch_size=batch))


def own_cost_per_env_step(envs_per_runner: int, batch: int, steps: int = 2000) -> dict[str, float]:
    """Seconds per env step spent in the shield connector and in the STL callback, timed around
    those pieces on a local env runner sampling with ours."""
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    from callbacks.stl import STLCallbacks
    from stlmarl.rllib.shield_connector import ShieldConnector

    spent = {"shield connector": 0.0, "STL reward callback": 0.0}
    add_time(ShieldConnector, "__call__", spent, "shield connector")
    for hook in ("on_episode_start", "on_episode_step", "on_episode_end"):
        add_time(STLCallbacks, hook, spent, "STL reward callback")
    config = bench_config(ours=True, batch=batch, envs_per_runner=envs_per_runner, env_runners=0, run_seed=1)
    runner = MultiAgentEnvRunner(config=config)
    runner.sample(num_timesteps=200)
    for key in spent:
        spent[key] = 0.0
    runner.sample(num_timesteps=steps)
    runner.stop()
    return {key: value / steps for key, value in spent.items()}


def print_table(steps: dict, agent_steps: dict, seconds: dict) -> tuple[dict, dict]:
    rates = {name: steps[name] / seconds[name] for name in steps}
    agent_rates = {name: agent_steps[name] / seconds[name] for name in steps}
    print(
        f"{'variant':34s} {'env steps':>10s} {'agent steps':>12s} {'seconds':>9s} {'env st/s':>9s} {'agent st/s':>10s}"
    )
    for name, count in steps.items():
        print(
            f"{name:34s} {count:10d} {agent_steps[name]:12d} {seconds[name]:9.2f} "
            f"{rates[name]:9.1f} {agent_rates[name]:10.1f}"
        )
    return rates, agent_rates


def iteration_shares(result: dict, seconds_per_iteration: float) -> None:
    """Where an iteration's time goes, from RLlib's (smoothed) timers of the last iteration."""
    timers = result.get("timers", {})
    runner = result["env_runners"]
    sampling = timers.get("env_runner_sampling_timer", float("nan"))
    learning = timers.get("learner_update_timer", float("nan"))
    print(f"  per iteration {seconds_per_iteration:.2f} s: sampling {sampling:.2f} s, learner update {learning:.2f} s")
    for key, value in sorted(runner.items()):  # RLlib's per-call means on the env runner
        if isinstance(value, float) and ("timer" in key or "connector" in key):
            print(f"    {key:40s} {value * 1e3:8.2f} ms per call")


def backend_shares(  # noqa: PLR0917
    variants: dict, per_iteration: dict, last: dict, own: dict, batch: int, envs_per_runner: int, iterations: int
) -> None:
    """Where the compiled backend's iteration goes (the learner timed around its update, the env
    step from RLlib's per-call timer, our two pieces timed on a local runner, the rest: RLlib's
    sampling loop), and the ceiling of the backend ratio: the highway iteration over the compiled
    one without its env step (what a free simulator would give)."""
    compiled, highway = variants
    vector_steps = batch / envs_per_runner
    env_step = {name: last[name]["env_runners"].get("env_step_timer", float("nan")) * vector_steps for name in variants}
    parts = {
        "learner update": LEARNER_SECONDS[compiled] / iterations,
        "env step": env_step[compiled],
        **{name: value * batch for name, value in own.items()},
    }
    parts["RLlib sampling loop and the rest"] = per_iteration[compiled] - sum(parts.values())
    print(f"{compiled}: {per_iteration[compiled]:.2f} s per iteration of {batch} env steps")
    for name, value in parts.items():
        print(f"  {name:34s} {value:6.3f} s  {value / per_iteration[compiled]:6.1%}")
    ceiling = per_iteration[highway] / (per_iteration[compiled] - env_step[compiled])
    print(f"ceiling of compiled / highway with a free simulator: {ceiling:.2f}x")


def compare_pair(variants: dict, iterations: int) -> tuple[dict, dict]:
    """Two variants side by side (one env runner each: both fit 2 CPUs): the table, then each
    one's learner seconds per iteration. Returns env steps/s and learner seconds per variant."""
    start_local_ray(log_to_driver=False)
    steps, agent_steps, seconds, _ = timed_rounds(variants, iterations)
    ray.shutdown()
    rates, _ = print_table(steps, agent_steps, seconds)
    learner = {name: LEARNER_SECONDS[name] / iterations for name in variants}
    for name, value in learner.items():
        print(f"  {name:32s} learner update {value:6.3f} s per iteration")
    return rates, learner


def compare_algorithms(common: dict, iterations: int) -> None:
    """Ours on MAPPO and on MAA2C: env steps/s and learner seconds per iteration."""
    variants = {f"ours, {name}": bench_config(ours=True, algorithm=name, **common) for name in ("mappo", "maa2c")}
    _, learner = compare_pair(variants, iterations)
    mappo, maa2c = learner.values()
    print(f"MAA2C / MAPPO learner time per iteration: {maa2c / mappo:.2f} (target <= 0.5)")


def compare_models(common: dict, iterations: int) -> None:
    """Ours on MAPPO with the MLP and with the GRU module: env steps/s and learner seconds."""
    variants = {f"ours, mappo, {model}": bench_config(ours=True, model=model, **common) for model in ("mlp", "gru")}
    rates, learner = compare_pair(variants, iterations)
    (mlp, gru), (mlp_learner, gru_learner) = rates.values(), learner.values()
    print(f"GRU / MLP env steps per second: {gru / mlp:.2f} (target >= 0.6)")
    print(f"GRU / MLP learner time per iteration: {gru_learner / mlp_learner:.2f}")


def compare_maddpg(common: dict, iterations: int) -> None:
    """Ours on Simple Coordination II with MAPPO and with MADDPG: env steps/s, learner updates/s."""
    variants = {f"ours, {name}, SC-II": mpe_config(name, **common) for name in ("mappo", "maddpg")}
    start_local_ray(log_to_driver=False)
    steps, agent_steps, seconds, _ = timed_rounds(variants, iterations)
    ray.shutdown()
    rates, _ = print_table(steps, agent_steps, seconds)
    for name in variants:
        learner = LEARNER_SECONDS[name]
        print(
            f"  {name:32s} {LEARNER_CALLS[name] / learner:7.1f} learner updates/s ({LEARNER_CALLS[name]} updates), "
            f"{learner / steps[name] * 1000:6.3f} learner s per 1000 env steps"
        )
    mappo, maddpg = rates.values()
    print(f"MADDPG / MAPPO env steps per second: {maddpg / mappo:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=6, help="timed iterations per variant")
    parser.add_argument("--batch", type=int, default=1024, help="env steps per iteration")
    parser.add_argument("--envs-per-runner", type=int, default=TrainConfig.envs_per_runner)
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="--compare sampler: these scenarios only (default: all three)"
    )
    parser.add_argument(
        "--compare", choices=("sampler", "backends", "overhead", "algorithms", "models", "maddpg", "all"),
        default="all",
        help="sampler: the batched sampler vs RLlib's env runner (bench.sampler_speed); "
        "backends: ours on the compiled vs the highway backend; overhead: ours vs plain PPO; "
        "algorithms: MAPPO vs MAA2C; models: MLP vs GRU; maddpg: MAPPO vs MADDPG on Simple Coordination II",
    )  # fmt: skip
    args = parser.parse_args()
    common = {"batch": args.batch, "envs_per_runner": args.envs_per_runner}
    if args.compare in ("sampler", "all"):
        from bench.sampler_speed import compare_sampler

        compare_sampler(
            iterations=args.iterations, batch=args.batch, envs_per_runner=args.envs_per_runner, scenarios=args.scenarios
        )
    if args.compare != "sampler":  # the heading of the comparisons below (the sampler's prints its own)
        print(f"1 env runner x {args.envs_per_runner} envs each, {args.batch} env steps per iteration")
    if args.compare in ("backends", "all"):
        start_local_ray(log_to_driver=False)
        variants = {
            f"ours, {backend} backend": bench_config(ours=True, backend=backend, **common)
            for backend in ("compiled", "highway")
        }
        steps, agent_steps, seconds, last = timed_rounds(variants, args.iterations)
        ray.shutdown()
        rates, _ = print_table(steps, agent_steps, seconds)
        compiled, highway = rates.values()
        print(f"compiled / highway backend, env steps per second: {compiled / highway:.2f}x (target >= 2.5x)")
        for name in variants:
            print(name)
            iteration_shares(last[name], seconds[name] / args.iterations)
        start_local_ray(log_to_driver=False)
        own = own_cost_per_env_step(args.envs_per_runner, args.batch)
        ray.shutdown()
        per_iteration = {name: seconds[name] / args.iterations for name in variants}
        backend_shares(variants, per_iteration, last, own, args.batch, args.envs_per_runner, args.iterations)
    if args.compare in ("algorithms", "all"):
        compare_algorithms(common, args.iterations)
    if args.compare in ("models", "all"):
        compare_models(common, args.iterations)
    if args.compare in ("maddpg", "all"):
        compare_maddpg(common, args.iterations)
    if args.compare in ("overhead", "all"):
        start_local_ray(log_to_driver=False)
        variants = {name: bench_config(ours=ours, **common) for name, ours in
                    (("ours (STL reward + shield)", True), ("plain PPO", False))}  # fmt: skip
        steps, agent_steps, seconds, _ = timed_rounds(variants, args.iterations)
        ray.shutdown()
        rates, agent_rates = print_table(steps, agent_steps, seconds)
        (ours, plain), (ours_agents, plain_agents) = rates.values(), agent_rates.values()
        print(f"overhead per env step:   {plain / ours - 1:+.1%} (target <= 25%)")
        print(
            f"overhead per agent step: {plain_agents / ours_agents - 1:+.1%} (without the shield agents crash and "
            "leave, so plain PPO's env steps carry fewer agent steps: the learner and RLlib work per agent step)"
        )
        start_local_ray(log_to_driver=False)
        own = own_cost_per_env_step(args.envs_per_runner, args.batch)
        ray.shutdown()
        plain_step = 1.0 / plain
        for key, value in own.items():
            print(f"  {key:28s} {value * 1e6:7.0f} us per env step = {value / plain_step:6.1%} of plain PPO's env step")
        total = sum(own.values())
        print(f"our pieces alone: {total * 1e6:.0f} us per env step = {total / plain_step:+.1%} of plain PPO's")


if __name__ == "__main__":
    main()
