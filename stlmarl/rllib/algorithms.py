"""Algorithm builders on RLlib's new API stack: MAPPO now (MAA2C joins with its issue).

:func:`mappo_config` returns a ready ``PPOConfig``: RLlib's own PPO learner, our
:class:`~stlmarl.rllib.mappo.MaskedActorCritic` module (shared by all agents, or one per agent),
the shield connector when the shield is on, and the caller's callbacks (STL reward and metrics
live in the ``callbacks`` package, above this one). :func:`restore` loads a checkpoint and then
pushes the weights to every env runner, blocking.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from .mappo import MaskedActorCritic
from .shield_connector import shield_connector

SHARED_POLICY = "shared"


@dataclass
class PPOSettings:
    """PPO hyper-parameters; batch sizes count env steps (all agents of one step are one)."""

    train_batch_size: int = 1024  # env steps per training iteration (over all env runners)
    minibatch_size: int = 256
    num_epochs: int = 5
    lr: float = 3e-4
    gamma: float = 0.99
    lambda_: float = 0.95
    clip_param: float = 0.2
    entropy_coeff: float = 0.01
    vf_loss_coeff: float = 0.5
    # RLlib clamps the squared value error at this (default 10), which zeroes the critic's gradient
    # wherever the error is larger: with returns of -100 and more the critic never learns them
    vf_clip_param: float = math.inf
    grad_clip: float = 10.0
    model: dict[str, Any] = field(default_factory=dict)  # MaskedActorCritic model_config


def _share(agent_id: Any, episode: Any = None, **kwargs) -> str:
    return SHARED_POLICY


def _own(agent_id: Any, episode: Any = None, **kwargs) -> str:
    return str(agent_id)


def mappo_config(
    *,
    env: str,
    env_config: dict[str, Any],
    agents: Sequence[str],
    callbacks: Callable[[], Any],
    shield_spec: str | Path | None = None,
    shield_correction: bool = False,
    shared_policy: bool = True,
    seed: int = 0,
    env_runners: int = 2,
    envs_per_runner: int = 8,
    settings: PPOSettings | None = None,
) -> PPOConfig:
    """MAPPO on the registered env ``env``; the shield is on when ``shield_spec`` is given.

    ``shield_correction=True`` is refused (ValueError): the training shield masks actions only;
    an action certified thanks to a CBF-QP correction would run with its nominal control."""
    if shield_correction:
        raise ValueError(
            "shield_correction=True is not supported in training: the shield connector masks actions in one "
            "batched pass without CBF-QP corrections, and the env runner cannot apply a corrected control; "
            "use traffic_jam.parallel_env(shield=True, shield_correction=True) outside RLlib"
        )
    settings = settings or PPOSettings()
    module = RLModuleSpec(module_class=MaskedActorCritic, model_config=dict(settings.model))
    policies = [SHARED_POLICY] if shared_policy else [str(a) for a in agents]
    config = (
        PPOConfig()
        # RLlib's env check steps random actions and then wants every agent that got an
        # observation still in ``env.agents``; ours leave in the step they finish (tests cover
        # the adapter instead: tests/rllib/test_env.py)
        .environment(env=env, env_config=dict(env_config), disable_env_checking=True)
        .multi_agent(policies=set(policies), policy_mapping_fn=_share if shared_policy else _own)
        # one spec for every policy: RLlib then builds the env runners' copies inference-only
        .rl_module(rl_module_spec=module)
        .env_runners(
            num_env_runners=env_runners,
            num_envs_per_env_runner=envs_per_runner,
            rollout_fragment_length="auto",
            env_to_module_connector=(shield_connector(shield_spec) if shield_spec is not None else None),
        )
        .training(
            train_batch_size_per_learner=settings.train_batch_size,
            minibatch_size=settings.minibatch_size,
            num_epochs=settings.num_epochs,
            lr=settings.lr,
            gamma=settings.gamma,
            lambda_=settings.lambda_,
            clip_param=settings.clip_param,
            entropy_coeff=settings.entropy_coeff,
            vf_loss_coeff=settings.vf_loss_coeff,
            vf_clip_param=settings.vf_clip_param,
            grad_clip=settings.grad_clip,
            use_kl_loss=False,
        )
        .callbacks(callbacks_class=callbacks)
        .debugging(seed=seed)
        .reporting(metrics_num_episodes_for_smoothing=20)
    )
    return config


def restore(algorithm: Algorithm, path: str | Path, *, timeout_s: float = 120.0) -> None:
    """Load ``path`` into ``algorithm`` and sync the weights to every env runner, waiting up to
    ``timeout_s`` (without the blocking sync a remote runner can keep sampling with stale
    weights)."""
    algorithm.restore_from_path(str(Path(path).resolve()))
    algorithm.env_runner_group.sync_weights(
        from_worker_or_learner_group=algorithm.learner_group,
        inference_only=True,
        timeout_seconds=timeout_s,
    )
