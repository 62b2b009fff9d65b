"""Our Traffic-jam env against stock highway-v0, side by side in one process: steps/s and ratio.

How to run:  .venv/bin/python -m bench.traffic_env_speed [--seconds 5]

Both run the same number of controlled agents (3, then 6) and other vehicles (our broken-down
vehicles; highway-v0's traffic), 4 lanes and the same simulation (15 Hz) and policy (5 Hz)
frequencies, with uniformly random actions; highway-v0 uses its multi-agent ``Kinematics``
observation (pandas), ours computes observations, STL signals and the global state with numpy
from the scene snapshot. The two are timed in alternating rounds; the best round counts.
Target: ours >= 5x highway-v0.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import highway_env  # noqa: F401 - registers highway-v0
import numpy as np

from envs import traffic_jam


def stock_env(n_agents: int, n_others: int):
    config = {
        "controlled_vehicles": n_agents,
        "vehicles_count": n_others,
        "lanes_count": 4,
        "observation": {"type": "MultiAgentObservation", "observation_config": {"type": "Kinematics"}},
        "action": {"type": "MultiAgentAction", "action_config": {"type": "DiscreteMetaAction"}},
        "policy_frequency": 5,
        "simulation_frequency": 15,
        "duration": 10**6,
    }
    return gym.make("highway-v0", config=config).unwrapped


def run_stock(env, seconds: float, rng) -> float:
    env.reset(seed=int(rng.integers(1 << 30)))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(
            tuple(int(a) for a in rng.integers(0, 5, env.config["controlled_vehicles"]))
        )
        steps += 1
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    return steps / (time.perf_counter() - start)


def run_ours(env, seconds: float, rng) -> float:
    env.reset(seed=int(rng.integers(1 << 30)))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not env.agents:
            env.reset(seed=int(rng.integers(1 << 30)))
        n_actions = env.action_space(env.possible_agents[0]).n
        env.step({agent: int(rng.integers(n_actions)) for agent in env.agents})
        env.state()
        steps += 1
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'agents':>6s} {'others':>6s} {'highway-v0':>12s} {'traffic-jam':>12s} {'ratio':>7s}")
    for n_agents, preset in ((3, {}), (6, traffic_jam.EXPANSION)):
        ours = traffic_jam.parallel_env(**{**preset, "n_agents": n_agents})
        n_others = len(ours.core.road.objects)
        stock = stock_env(n_agents, n_others)
        best_stock = best_ours = 0.0
        for _ in range(args.rounds):
            best_stock = max(best_stock, run_stock(stock, args.seconds, rng))
            best_ours = max(best_ours, run_ours(ours, args.seconds, rng))
        print(f"{n_agents:6d} {n_others:6d} {best_stock:10.1f}/s {best_ours:10.1f}/s {best_ours / best_stock:6.1f}x")


if __name__ == "__main__":
    main()
