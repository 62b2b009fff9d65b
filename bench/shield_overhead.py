"""The shield's cost per env step, against the env step itself, measured side by side.

How to run:  .venv/bin/python -m bench.shield_overhead [--steps 3000]

Runs Traffic-jam (3 agents), Traffic-jam Expansion (6 agents), Simple Coordination II and
Simple Spread II (3 and 4 agents) with a random policy over the allowed actions; on the same
steps it times the env step (the unshielded env's ``step``: simulation, observations, STL
signals, rewards) and the shield (``Shield.mask`` on the new
snapshot: predictions of every agent's every action, barriers, CBF check), without and with
CBF-QP corrections (Traffic-jam only), and batched: ``--batch`` envs masked in one ``Shield.mask_batch`` pass, as
the RLlib shield connector does for the envs of one env runner (times per env step). Prints
microseconds per step and the shield's share of the env step. Target: <= 25%.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np

from envs import traffic_jam
from envs.mpe import simple_coordination2, simple_spread2


def measure(factory, steps: int, correction: bool) -> tuple[float, float]:
    env = factory(shield=True, shield_correction=True) if correction else factory(shield=True)
    inner, shield = env.env, env.shield
    rng = np.random.default_rng(0)
    env_time = shield_time = 0.0
    done = seed = 0
    obs, _ = env.reset(seed=seed)
    while done < steps:
        if not env.agents:
            seed += 1
            obs, _ = env.reset(seed=seed)
        actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        start = time.perf_counter()
        observations, *_ = inner.step(actions)
        middle = time.perf_counter()
        mask = shield.mask(inner.snapshot()) if inner.agents else env._mask
        end = time.perf_counter()
        env_time, shield_time = env_time + middle - start, shield_time + end - middle
        env._mask = mask
        env.agents = list(inner.agents)
        obs = env._wrap({a: observations[a] for a in env.agents})
        done += 1
    return env_time / steps, shield_time / steps


def measure_batched(factory, steps: int, n_envs: int) -> tuple[float, float]:
    """Like :func:`measure`, with ``n_envs`` envs masked in one ``Shield.mask_batch`` pass (as
    the RLlib shield connector does on an env runner); times are per env step."""
    envs = [factory(shield=True) for _ in range(n_envs)]
    shield = envs[0].shield
    rng = np.random.default_rng(0)
    observations = [env.reset(seed=i)[0] for i, env in enumerate(envs)]
    seed = n_envs
    env_time = shield_time = 0.0
    for _ in range(steps // n_envs):
        start = time.perf_counter()
        for i, env in enumerate(envs):
            inner = env.env
            if not inner.agents:
                inner.reset(seed=seed)
                seed += 1
                continue
            mask = env._mask
            actions = {a: int(rng.choice(np.flatnonzero(mask[env.agent_index[a]]))) for a in inner.agents}
            observations[i], *_ = inner.step(actions)
        middle = time.perf_counter()
        masks, _ = shield.mask_batch([env.env.snapshot() for env in envs])
        end = time.perf_counter()
        for env, mask in zip(envs, masks, strict=True):
            env._mask = mask
        env_time, shield_time = env_time + middle - start, shield_time + end - middle
    done = (steps // n_envs) * n_envs
    return env_time / done, shield_time / done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch", type=int, default=8, help="envs per batched shield pass")
    args = parser.parse_args()
    print(f"{'scenario':22s} {'agents':>6s} {'QP':>4s} {'envs':>5s} {'env step':>10s} {'shield':>10s} {'share':>7s}")
    cases = [
        ("traffic_jam", 3, traffic_jam.parallel_env, (False, True)),
        ("traffic_jam_expansion", 6, traffic_jam.expansion_parallel_env, (False, True)),
    ]
    for name, module in (("simple_coordination2", simple_coordination2), ("simple_spread2", simple_spread2)):
        for n in (3, 4):
            cases.append((name, n, functools.partial(module.parallel_env, N=n), (False,)))
    for name, n_agents, factory, corrections in cases:
        for correction in corrections:
            env_t, shield_t = measure(factory, args.steps, correction)
            print(
                f"{name:22s} {n_agents:6d} {'on' if correction else 'off':>4s} {1:5d} {env_t * 1e6:8.0f}us "
                f"{shield_t * 1e6:8.0f}us {shield_t / env_t:6.0%}",
                flush=True,
            )
        env_t, shield_t = measure_batched(factory, args.steps, args.batch)
        print(
            f"{name:22s} {n_agents:6d} {'off':>4s} {args.batch:5d} {env_t * 1e6:8.0f}us {shield_t * 1e6:8.0f}us "
            f"{shield_t / env_t:6.0%}   (one mask_batch pass for {args.batch} envs, per env step)",
            flush=True,
        )


if __name__ == "__main__":
    main()
