"""Our MPE scenarios against mpe2's stock ``simple_spread_v4``, side by side in one process.

How to run:  .venv/bin/python -m bench.mpe_env_speed [--seconds 2] [--rounds 3]

Each env is mpe2's ``parallel_env`` (PettingZoo's AEC-to-parallel conversion) with the same N,
stepped with uniformly random actions, ``state()`` read every step (the critic's input, as the
RLlib adapter reads it). Ours also compute every STL signal (the coast gaps included) and the
infos each step, and have twice the landmarks; each on its compiled backend (the default,
:mod:`envs.mpe.compiled`) and on mpe2's (the reference). Rounds alternate between the envs; the
best round of each counts. Target: ours >= 0.8x stock on mpe2's backend.

``(batch of B)``: B compiled envs stepped as one (:class:`envs.mpe.batched.MPEBatch`, the batched
sampler's core; ``--batch``, default 16, as a sweep cell's env runner holds): env steps/s over
all B, the envs whose episodes ended reset together (``MPEBatch.reset``), with the same observations,
``state()``, rewards, infos and shield scenes as the envs stepped one by one. Target (issue 38):
>= 20x stock at N = 3.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from mpe2 import simple_spread_v4

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.batched import MPEBatch


def steps_per_second(env, seconds: float, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    steps, episode = 0, 0
    env.reset(seed=episode)
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not env.agents:
            episode += 1
            env.reset(seed=episode)
        env.step({agent: int(rng.integers(5)) for agent in env.agents})
        env.state()
        steps += 1
    return steps / (time.perf_counter() - start)


class BatchOf:
    """``size`` compiled envs of one scenario as an :class:`MPEBatch`, for :func:`batch_steps_per_second`."""

    def __init__(self, module, n: int, size: int):
        self.envs = [module.parallel_env(N=n) for _ in range(size)]
        for k, env in enumerate(self.envs):
            env.reset(seed=k)
        self.batch = MPEBatch(self.envs)


def batch_steps_per_second(group: BatchOf, seconds: float, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    batch, steps = group.batch, 0
    shape = batch.position.shape[:2]
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        out = batch.step(rng.integers(5, size=shape))
        steps += len(batch)
        ended = np.flatnonzero(out.truncated).tolist()
        for index in ended:
            batch.end(index)
        if ended:  # new episodes, as the batched sampler starts them (unseeded, computed together)
            batch.reset(ended)
    return steps / (time.perf_counter() - start)


def measure(env, seconds: float) -> float:
    """Env steps/s of a PettingZoo env or of a :class:`BatchOf`."""
    return (batch_steps_per_second if isinstance(env, BatchOf) else steps_per_second)(env, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="per env and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batch", type=int, default=16, help="envs of the batched core")
    args = parser.parse_args()
    print(f"{'N':>2s} {'env':32s} {'steps/s':>9s} {'/ stock':>8s}")
    for n in (3, 4):
        envs = {"simple_spread_v4": simple_spread_v4.parallel_env(N=n)}
        for module in (simple_coordination2, simple_spread2):
            for backend in ("compiled", "mpe2"):
                envs[f"{module.__name__.rsplit('.', 1)[1]} ({backend})"] = module.parallel_env(N=n, backend=backend)
            envs[f"{module.__name__.rsplit('.', 1)[1]} (batch of {args.batch})"] = BatchOf(module, n, args.batch)

        for env in envs.values():  # compile (numba) and warm up outside the timing
            measure(env, 0.2)
        best = dict.fromkeys(envs, 0.0)
        for _ in range(args.rounds):
            for name, env in envs.items():
                best[name] = max(best[name], measure(env, args.seconds))
        for name, rate in best.items():
            print(f"{n:2d} {name:32s} {rate:9.0f} {rate / best['simple_spread_v4']:7.2f}x", flush=True)


if __name__ == "__main__":
    main()
