"""Env steps per second of the whole MAPPO training loop: with the STL reward and the shield,
against the same PPO without them, side by side in one run.

How to run:  .venv/bin/python -m bench.training_throughput [--iterations 6] [--batch 1024]

Both algorithms are the same RLlib PPO with the same MaskedActorCritic module, env adapter, env
runners (1 each, 2 envs per runner) and batch; "ours" adds the STL reward callback (reward
rewritten every step, episode metrics) and the shield connector (an action mask per step),
"plain" trains on the env's reward with no mask. Iterations alternate between the two after one
warm-up iteration each, and are timed here around ``algo.train()`` (RLlib's ``timers`` are
smoothed averages). Prints env steps/s of each and the overhead of ours. Target: <= 25%.
"""

from __future__ import annotations

import argparse
import time

import ray
from ray.rllib.callbacks.callbacks import RLlibCallback

from callbacks.stl import stl_callbacks
from envs.scenarios import get_scenario
from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env

ENV = "traffic_jam_bench"


def build(*, ours: bool, batch: int):
    scenario = get_scenario("traffic_jam")
    register_scenario_env(ENV, scenario.make_env)
    return mappo_config(
        env=ENV,
        env_config={"run_seed": 0},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=stl_callbacks(scenario.spec_path, reward="stl") if ours else RLlibCallback,
        shield_spec=scenario.spec_path if ours else None,
        env_runners=1,
        envs_per_runner=2,
        settings=PPOSettings(train_batch_size=batch, minibatch_size=256, num_epochs=5),
    ).build_algo()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=6, help="timed iterations per variant")
    parser.add_argument("--batch", type=int, default=1024, help="env steps per iteration")
    args = parser.parse_args()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    algos = {
        "ours (STL reward + shield)": build(ours=True, batch=args.batch),
        "plain PPO": build(ours=False, batch=args.batch),
    }
    seconds = dict.fromkeys(algos, 0.0)
    steps = dict.fromkeys(algos, 0)
    for algo in algos.values():  # warm-up: actor start, first weight sync, torch init
        algo.train()
    for _ in range(args.iterations):
        for name, algo in algos.items():
            start = time.perf_counter()
            result = algo.train()
            seconds[name] += time.perf_counter() - start
            steps[name] += int(result["env_runners"]["num_env_steps_sampled"])
    for algo in algos.values():
        algo.stop()
    ray.shutdown()
    rates = {name: steps[name] / seconds[name] for name in algos}
    print(f"{'variant':30s} {'env steps':>10s} {'seconds':>9s} {'steps/s':>9s}")
    for name in algos:
        print(f"{name:30s} {steps[name]:10d} {seconds[name]:9.2f} {rates[name]:9.1f}")
    ours, plain = rates.values()
    print(f"overhead of the STL reward + shield: {plain / ours - 1:+.1%} time per env step (target <= 25%)")


if __name__ == "__main__":
    main()
