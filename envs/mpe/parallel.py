"""The two-stage scenarios' parallel envs: PettingZoo's ``parallel_wrapper_fn`` with the
backend (:mod:`.compiled`, or mpe2's AEC-to-parallel conversion) and the shield."""

from __future__ import annotations

import inspect
from pathlib import Path

from pettingzoo.utils.conversions import aec_to_parallel_wrapper

from envs.shielded import ShieldedParallelEnv
from envs.specs import spec_path
from stlmarl.checks import ConfigError, key_path

from .compiled import CompiledParallelEnv
from .model import MPEModel
from .raw import TwoStageEnv


class MPEParallelEnv(aec_to_parallel_wrapper):
    """PettingZoo's AEC-to-parallel conversion, forwarding the shield's view of the raw env."""

    def snapshot(self):
        return self.unwrapped.snapshot()

    def scenario_model(self) -> MPEModel:
        return self.unwrapped.scenario_model()


#: how a parallel env steps: ``compiled`` (:mod:`.compiled`, the default) or ``mpe2`` (PettingZoo's
#: AEC-to-parallel conversion over mpe2's env: the reference)
BACKENDS = ("compiled", "mpe2")


def parallel_wrapper_fn(env_fn, default_spec: str):
    """PettingZoo's ``parallel_wrapper_fn`` plus the shield and the backend (``backend="compiled"``,
    :mod:`.compiled`; ``"mpe2"``: the reference): ``parallel_env(shield=True)`` wraps
    the env in :class:`envs.shielded.ShieldedParallelEnv`. ``parallel_env(spec=PATH)`` reads the
    scenario's constants and the shield from a user's STL spec file (default
    ``envs/specs/<default_spec>.yaml``); ``shield_spec`` overrides the shield's alone."""

    own = [name for name in inspect.signature(TwoStageEnv.__init__).parameters if name not in ("self", "spec")]
    known = [*own, "backend", "shield", "shield_spec", "spec"]

    def parallel_env(
        *,
        backend: str = "compiled",
        shield: bool = False,
        shield_spec: str | Path | None = None,
        spec: str | Path | None = None,
        **kwargs,
    ):
        unknown = sorted(set(kwargs) - set(own))
        if unknown:
            raise ConfigError(key_path(default_spec, unknown[0]), f"unknown key; allowed: {', '.join(known)}")
        if backend not in BACKENDS:
            raise ConfigError(key_path(default_spec, "backend"), f"must be one of {list(BACKENDS)}, got {backend!r}")
        if backend == "compiled":
            env = CompiledParallelEnv(env_fn(spec=spec, **kwargs).unwrapped)
        else:
            env = MPEParallelEnv(env_fn(spec=spec, **kwargs))
        if not shield:
            return env
        return ShieldedParallelEnv(env, shield_spec or spec or spec_path(default_spec))

    return parallel_env
