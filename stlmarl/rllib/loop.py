"""The training loop every job, bench and test drives an RLlib algorithm with.

>>> for it in training_iterations(algo, env_steps=300_000):
...     run.log_metrics(it.metrics, step=it.env_steps)

Each item is one ``algo.train()``: the env steps sampled so far (the x axis of every curve), its
flat metrics (:func:`~stlmarl.rllib.results.flat_metrics`) with its wall seconds and env steps
per second, and RLlib's result. The loop stops at the budget and raises
:class:`~stlmarl.rllib.results.SamplingStalledError` when the env runners sample nothing for
:data:`~stlmarl.rllib.results.STALL_TIMEOUT_S` (an env that fails every time).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from stlmarl.rllib.results import flat_metrics, progress


@dataclass(frozen=True)
class Iteration:
    """One training iteration's outcome."""

    number: int  # 1, 2, ... (continuing ``start_iteration``)
    env_steps: int  # sampled so far, over the algorithm's lifetime
    new_env_steps: int  # sampled in this iteration
    seconds: float  # wall seconds of ``algo.train()``
    #: the platform's metric names (``train/...``, ``learner/...``) and ``time/iteration_s``,
    #: ``time/env_steps_per_s``
    metrics: dict[str, float]
    result: Mapping[str, Any]  # RLlib's result dict


def training_iterations(
    algo,
    *,
    env_steps: int | None = None,
    iterations: int | None = None,
    start_steps: int = 0,
    start_iteration: int = 0,
) -> Iterator[Iteration]:
    """Call ``algo.train()`` until ``env_steps`` env steps are sampled in all (counting from
    ``start_steps``, a restored checkpoint's) or ``iterations`` are done, whichever comes first;
    neither: until the caller stops asking."""
    steps, stalled, done = start_steps, None, 0
    while (env_steps is None or steps < env_steps) and (iterations is None or done < iterations):
        start = time.perf_counter()
        result = algo.train()
        seconds = time.perf_counter() - start
        done += 1
        new_steps, stalled = progress(result, steps, stalled)
        metrics = flat_metrics(result)
        metrics["time/iteration_s"] = seconds
        metrics["time/env_steps_per_s"] = (new_steps - steps) / seconds
        yield Iteration(start_iteration + done, new_steps, new_steps - steps, seconds, metrics, result)
        steps = new_steps
