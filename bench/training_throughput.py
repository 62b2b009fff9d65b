"""Env steps per second of the whole MAPPO training loop: with the STL reward and the shield,
against the same PPO without them, side by side in one run.

How to run:  .venv/bin/python -m bench.training_throughput [--iterations 6] [--batch 1024]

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
import time

import ray
from ray.rllib.callbacks.callbacks import RLlibCallback

from callbacks.stl import stl_callbacks
from envs.scenarios import get_scenario
from jobs.train import TrainConfig
from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env

ENV = "traffic_jam_bench"


def bench_config(*, ours: bool, batch: int, envs_per_runner: int, env_runners: int = 1, run_seed: int = 0):
    """The PPO config of one variant: ours (STL reward + shield) or plain."""
    scenario = get_scenario("traffic_jam")
    register_scenario_env(ENV, scenario.make_env)
    return mappo_config(
        env=ENV,
        env_config={"run_seed": run_seed},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=stl_callbacks(scenario.spec_path, reward="stl") if ours else RLlibCallback,
        shield_spec=scenario.spec_path if ours else None,
        env_runners=env_runners,
        envs_per_runner=envs_per_runner,
        settings=PPOSettings(train_batch_size=batch, minibatch_size=256, num_epochs=5),
    )


def own_cost_per_env_step(envs_per_runner: int, batch: int, steps: int = 2000) -> dict[str, float]:
    """Seconds per env step spent in the shield connector and in the STL callback, timed around
    those pieces on a local env runner sampling with ours."""
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    from callbacks.stl import STLCallbacks
    from stlmarl.rllib.shield_connector import ShieldConnector

    spent = {"shield connector": 0.0, "STL reward callback": 0.0}

    def timed(cls, method: str, key: str) -> None:
        original = getattr(cls, method)

        def wrapper(self, *args, **kwargs):
            start = time.perf_counter()
            try:
                return original(self, *args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - start

        setattr(cls, method, wrapper)

    timed(ShieldConnector, "__call__", "shield connector")
    for hook in ("on_episode_start", "on_episode_step", "on_episode_end"):
        timed(STLCallbacks, hook, "STL reward callback")
    config = bench_config(ours=True, batch=batch, envs_per_runner=envs_per_runner, env_runners=0, run_seed=1)
    runner = MultiAgentEnvRunner(config=config)
    runner.sample(num_timesteps=200)
    for key in spent:
        spent[key] = 0.0
    runner.sample(num_timesteps=steps)
    runner.stop()
    return {key: value / steps for key, value in spent.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=6, help="timed iterations per variant")
    parser.add_argument("--batch", type=int, default=1024, help="env steps per iteration")
    parser.add_argument("--envs-per-runner", type=int, default=TrainConfig.envs_per_runner)
    args = parser.parse_args()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    algos = {
        name: bench_config(ours=ours, batch=args.batch, envs_per_runner=args.envs_per_runner).build_algo()
        for name, ours in (("ours (STL reward + shield)", True), ("plain PPO", False))
    }
    seconds = dict.fromkeys(algos, 0.0)
    steps = dict.fromkeys(algos, 0)
    agent_steps = dict.fromkeys(algos, 0)
    for algo in algos.values():  # warm-up: actor start, first weight sync, torch init
        algo.train()
    for _ in range(args.iterations):
        for name, algo in algos.items():
            start = time.perf_counter()
            result = algo.train()
            seconds[name] += time.perf_counter() - start
            runners = result["env_runners"]
            steps[name] += int(runners["num_env_steps_sampled"])
            agent_steps[name] += int(sum(runners["num_agent_steps_sampled"].values()))
    for algo in algos.values():
        algo.stop()
    ray.shutdown()
    rates = {name: steps[name] / seconds[name] for name in algos}
    agent_rates = {name: agent_steps[name] / seconds[name] for name in algos}
    print(f"1 env runner x {args.envs_per_runner} envs each, {args.batch} env steps per iteration")
    print(
        f"{'variant':30s} {'env steps':>10s} {'agent steps':>12s} {'seconds':>9s} {'env st/s':>9s} {'agent st/s':>10s}"
    )
    for name in algos:
        print(
            f"{name:30s} {steps[name]:10d} {agent_steps[name]:12d} {seconds[name]:9.2f} "
            f"{rates[name]:9.1f} {agent_rates[name]:10.1f}"
        )
    (ours, plain), (ours_agents, plain_agents) = rates.values(), agent_rates.values()
    print(f"overhead per env step:   {plain / ours - 1:+.1%} (target <= 25%)")
    print(
        f"overhead per agent step: {plain_agents / ours_agents - 1:+.1%} (without the shield agents crash and "
        "leave, so plain PPO's env steps carry fewer agent steps: the learner and RLlib work per agent step)"
    )
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    own = own_cost_per_env_step(args.envs_per_runner, args.batch)
    ray.shutdown()
    plain_step = 1.0 / plain
    for key, value in own.items():
        print(f"  {key:28s} {value * 1e6:7.0f} us per env step = {value / plain_step:6.1%} of plain PPO's env step")
    total = sum(own.values())
    share = total / plain_step
    print(f"our pieces alone: {total * 1e6:.0f} us per env step = {share:+.1%} of plain PPO's (target <= 25%)")


if __name__ == "__main__":
    main()
