"""Traffic-jam's two backends against stock highway-v0, side by side in one process: steps/s and ratios.

How to run:  .venv/bin/python -m bench.traffic_env_speed [--seconds 3] [--rounds 3]

Three envs with the same number of controlled agents (3, then 6) and other vehicles, 4 lanes and
the same simulation (15 Hz) and policy (5 Hz) frequencies, uniformly random actions:

- ``highway-v0``: stock, multi-agent ``Kinematics`` observation (pandas) and DiscreteMetaAction.
- ``ours/highway``: Traffic-jam on highway-env's ``Road`` and vehicle objects (``backend="highway"``).
- ``ours/compiled``: the same scene stepped by ``envs/traffic_jam/engine.py`` (the default).

Both of ours compute observations, every STL signal, the rewards and the global state each step.
What the comparison with stock highway-v0 does not equalize: its other vehicles are IDM/MOBIL
drivers that act and move every frame (ours are standing broken-down cars, still collision-checked
every frame), and it resets on the first crash (ours go on with wrecks). ``compiled / highway`` is
the like-for-like ratio (same scene, same rules, same outputs). Rounds alternate between the envs;
the best round of each counts. Targets: compiled >= 50x highway-v0 and >= 10x our highway backend.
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
        _, _, terminated, truncated, _ = env.step(tuple(rng.integers(0, 5, env.config["controlled_vehicles"]).tolist()))
        steps += 1
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    return steps / (time.perf_counter() - start)


def run_ours(env, seconds: float, rng) -> float:
    env.reset(seed=int(rng.integers(1 << 30)))
    n_actions = env.action_space(env.possible_agents[0]).n
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not env.agents:
            env.reset(seed=int(rng.integers(1 << 30)))
        actions = rng.integers(n_actions, size=len(env.agents)).tolist()  # one draw: harness cost stays small
        env.step(dict(zip(env.agents, actions, strict=True)))
        env.state()
        steps += 1
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    header = f"{'agents':>6s} {'others':>6s} {'highway-v0':>12s} {'ours/highway':>13s} {'ours/compiled':>14s}"
    print(f"{header} {'comp/v0':>8s} {'comp/hw':>8s} {'hw/v0':>6s}")
    for n_agents, preset in ((3, {}), (6, traffic_jam.EXPANSION)):
        config = {**preset, "n_agents": n_agents}
        ours = {b: traffic_jam.parallel_env(**config, backend=b) for b in ("highway", "compiled")}
        n_others = len(ours["highway"].core.road.objects)
        stock = stock_env(n_agents, n_others)
        run_ours(ours["compiled"], 0.5, rng)  # numba's first compile (or cache load) outside the timing
        best = {"stock": 0.0, "highway": 0.0, "compiled": 0.0}
        for _ in range(args.rounds):
            best["stock"] = max(best["stock"], run_stock(stock, args.seconds, rng))
            for backend, env in ours.items():
                best[backend] = max(best[backend], run_ours(env, args.seconds, rng))
        s, h, c = best["stock"], best["highway"], best["compiled"]
        print(
            f"{n_agents:6d} {n_others:6d} {s:10.1f}/s {h:11.1f}/s {c:12.1f}/s {c / s:7.1f}x {c / h:7.1f}x {h / s:5.1f}x"
        )


if __name__ == "__main__":
    main()
