"""The benches' timing helpers: a method's seconds added up, alternating training rounds."""

from __future__ import annotations

import time


def add_time(owner, method: str, spent: dict[str, float], key: str) -> None:
    """Wrap ``owner.method`` (a class's, or one instance's) so that each call adds its wall
    seconds to ``spent[key]``."""
    original = getattr(owner, method)

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - start

    setattr(owner, method, wrapper)


def timed_rounds(variants: dict, iterations: int) -> tuple[dict, dict, dict, dict]:
    """Build each variant's algorithm, one warm-up iteration each, then ``iterations`` rounds
    alternating between them, each timed around ``algo.train()`` by the platform's training loop
    (:func:`stlmarl.rllib.loop.training_iterations`). Returns env steps, agent steps, seconds and
    the last result per variant."""
    from stlmarl.rllib.loop import training_iterations

    algos = {name: config.build_algo() for name, config in variants.items()}
    loops = {name: training_iterations(algo) for name, algo in algos.items()}
    seconds, steps, agent_steps, last = dict.fromkeys(algos, 0.0), dict.fromkeys(algos, 0), dict.fromkeys(algos, 0), {}
    for name, algo in algos.items():  # warm-up: actor start, first weight sync, torch init, numba cache load
        next(loops[name])
        _time_learner(algo, name)
    for _ in range(iterations):
        for name, loop in loops.items():
            it = next(loop)
            seconds[name] += it.seconds
            steps[name] += it.new_env_steps
            agent_steps[name] += int(sum(it.result["env_runners"]["num_agent_steps_sampled"].values()))
            last[name] = it.result
    for algo in algos.values():
        algo.stop()
    return steps, agent_steps, seconds, last


#: [s] per variant: the time spent in ``learner_group.update`` (after the warm-up), and its calls
LEARNER_SECONDS: dict[str, float] = {}
LEARNER_CALLS: dict[str, int] = {}


def _time_learner(algo, name: str) -> None:
    """Wrap this algorithm's ``learner_group.update`` to add its time to ``LEARNER_SECONDS``."""
    group, original = algo.learner_group, algo.learner_group.update
    LEARNER_SECONDS[name], LEARNER_CALLS[name] = 0.0, 0

    def update(*args, **kwargs):
        LEARNER_CALLS[name] += 1
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            LEARNER_SECONDS[name] += time.perf_counter() - start

    group.update = update
