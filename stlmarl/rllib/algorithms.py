"""Algorithm builders on RLlib's new API stack: MAPPO and MAA2C.

:func:`mappo_config` returns a ready ``PPOConfig`` (``algorithm="maa2c"``: an
:class:`~stlmarl.rllib.a2c.A2CConfig`): RLlib's own PPO learner (or our A2C learner on it), our
:class:`~stlmarl.rllib.mappo.MaskedActorCritic` module (shared by all agents, or one per agent),
the shield connector when the shield is on, and the caller's callbacks (STL reward and metrics
live in the ``callbacks`` package, above this one). :func:`restore` loads a checkpoint and then
pushes the weights to every env runner, blocking.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from .a2c import A2CConfig
from .mappo import MaskedActorCritic
from .settings import PPOSettings
from .shield_connector import shield_connector

SHARED_POLICY = "shared"
#: the algorithms :func:`mappo_config` builds: their RLlib config classes
ALGORITHMS = {"mappo": PPOConfig, "maa2c": A2CConfig}


def _share(agent_id: Any, episode: Any = None, **kwargs) -> str:
    return SHARED_POLICY


def _own(agent_id: Any, episode: Any = None, **kwargs) -> str:
    return str(agent_id)


#: RLlib's fault tolerance (its defaults wait 60 s per restart and tolerate 100 failures in a row:
#: an env that fails on every reset would retry for over an hour): a failed env runner is restarted
#: after RESTART_DELAY_S, at most MAX_RESTARTS times in a training; CONSECUTIVE_FAILURES failed
#: iterations in a row stop it with RLlib's error
MAX_RESTARTS = 10
RESTART_DELAY_S = 1.0
CONSECUTIVE_FAILURES = 3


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
    algorithm: str = "mappo",
) -> PPOConfig:
    """MAPPO (or ``algorithm="maa2c"``) on the registered env ``env``; the shield is on when
    ``shield_spec`` is given.

    ``shield_correction=True`` is refused (ValueError): the training shield masks actions only;
    an action certified thanks to a CBF-QP correction would run with its nominal control."""
    if shield_correction:
        raise ValueError(
            "shield_correction=True is not supported in training: the shield connector masks actions in one "
            "batched pass without CBF-QP corrections, and the env runner cannot apply a corrected control; "
            "use traffic_jam.parallel_env(shield=True, shield_correction=True) outside RLlib"
        )
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {sorted(ALGORITHMS)}")
    settings = settings or PPOSettings()
    if algorithm == "maa2c":  # one gradient step on the whole batch, no clipping (stlmarl.rllib.a2c)
        update = {"num_epochs": 1, "minibatch_size": None}
    else:
        update = {
            "num_epochs": settings.num_epochs,
            "minibatch_size": settings.minibatch_size,
            "clip_param": settings.clip_param,
            "vf_clip_param": settings.vf_clip_param,
        }
    module = RLModuleSpec(module_class=MaskedActorCritic, model_config=dict(settings.model))
    policies = [SHARED_POLICY] if shared_policy else [str(a) for a in agents]
    config = (
        ALGORITHMS[algorithm]()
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
            rollout_fragment_length=settings.rollout_fragment_length,
            env_to_module_connector=(shield_connector(shield_spec) if shield_spec is not None else None),
        )
        .training(
            train_batch_size_per_learner=settings.train_batch_size,
            lr=settings.lr,
            gamma=settings.gamma,
            lambda_=settings.lambda_,
            entropy_coeff=settings.entropy_coeff,
            vf_loss_coeff=settings.vf_loss_coeff,
            grad_clip=settings.grad_clip,
            use_kl_loss=False,
            **update,
        )
        .fault_tolerance(
            restart_failed_env_runners=True,
            max_num_env_runner_restarts=MAX_RESTARTS,
            delay_between_env_runner_restarts_s=RESTART_DELAY_S,
            num_consecutive_env_runner_failures_tolerance=CONSECUTIVE_FAILURES,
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
