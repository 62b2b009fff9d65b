"""A Traffic-jam that fails on purpose, for the fault tests (importable by Ray's env runners)."""

from __future__ import annotations

import contextlib
import os

from envs import traffic_jam


class InjectedEnvError(RuntimeError):
    """The injected failure."""


def faulty_env(fail_once: str = "", fail_on_reset: bool = False, **config):
    """Traffic-jam whose ``step`` raises :class:`InjectedEnvError` once, in whichever process first finds
    the file ``fail_once`` (and removes it); with ``fail_on_reset``, every ``reset`` raises."""
    env = traffic_jam.parallel_env(**config)
    step, reset = env.step, env.reset

    def failing_step(actions):
        if fail_once:
            with contextlib.suppress(FileNotFoundError):
                os.remove(fail_once)  # one process wins
                raise InjectedEnvError(f"injected failure ({fail_once})")
        return step(actions)

    def failing_reset(*args, **kwargs):
        if fail_on_reset:
            raise InjectedEnvError("injected failure on every reset")
        return reset(*args, **kwargs)

    env.step, env.reset = failing_step, failing_reset
    return env
