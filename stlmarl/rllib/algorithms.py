"""Algorithm builders on RLlib's new API stack: MAPPO, MAA2C and MADDPG.

:func:`mappo_config` returns a ready ``PPOConfig`` (``algorithm="maa2c"``: an
:class:`~stlmarl.rllib.a2c.A2CConfig`): RLlib's own PPO learner (or our A2C learner on it), our
:class:`~stlmarl.rllib.mappo.MaskedActorCritic` module (shared by all agents, or one per agent),
the shield connector when the shield is on, and the caller's callbacks (STL reward and metrics
live in the ``callbacks`` package, above this one). :func:`maddpg_config` builds
:class:`~stlmarl.rllib.maddpg.MADDPGConfig` on the same env, runners, shield, callbacks and
fault tolerance. :func:`algorithm_config` builds any algorithm of
:data:`stlmarl.methods.ALGORITHMS` by its name (the one place that chooses a builder).
:func:`restore` loads a checkpoint and then pushes the weights to every env runner, blocking.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from stlmarl.methods import ALGORITHMS

from .a2c import A2CConfig
from .batched_runner import SAMPLERS, BatchedEnvRunner
from .lean import LeanPPOTorchLearner
from .maddpg import MADDPGConfig
from .maddpg_module import MADDPGModule
from .mappo import MaskedActorCritic
from .settings import MADDPGSettings, PPOSettings
from .shield_connector import shield_connector

SHARED_POLICY = "shared"
#: each algorithm's RLlib config class (:func:`mappo_config` builds the first two,
#: :func:`maddpg_config` the last); the names are :data:`stlmarl.methods.ALGORITHMS`'
CONFIG_CLASSES = {"mappo": PPOConfig, "maa2c": A2CConfig, "maddpg": MADDPGConfig}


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
    callbacks: Callable[[], Any] | None,
    shield_spec: str | Path | None = None,
    shield_correction: bool = False,
    shared_policy: bool = True,
    seed: int = 0,
    env_runners: int = 2,
    envs_per_runner: int = 8,
    settings: PPOSettings | None = None,
    algorithm: str = "mappo",
    sampler: str | None = None,
) -> PPOConfig:
    """MAPPO (or ``algorithm="maa2c"``) on the registered env ``env``; the shield is on when
    ``shield_spec`` is given.

    ``sampler``: ``"batched"`` (:class:`~stlmarl.rllib.batched_runner.BatchedEnvRunner`, stateless
    modules) or ``"rllib"`` (RLlib's own env runner and the shield connector); None: batched for
    a stateless module, rllib for a recurrent one.

    ``shield_correction=True`` is refused (ValueError): the training shield masks actions only;
    an action certified thanks to a CBF-QP correction would run with its nominal control."""
    if shield_correction:
        raise ValueError(
            "shield_correction=True is not supported in training: the shield connector masks actions in one "
            "batched pass without CBF-QP corrections, and the env runner cannot apply a corrected control; "
            "use traffic_jam.parallel_env(shield=True, shield_correction=True) outside RLlib"
        )
    if algorithm not in ALGORITHMS or ALGORITHMS[algorithm].settings != "ppo":
        known = sorted(name for name, a in ALGORITHMS.items() if a.settings == "ppo")
        raise ValueError(f"mappo_config builds {known}, not {algorithm!r} (MADDPG: maddpg_config)")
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
    if sampler is None:
        sampler = "rllib" if settings.model.get("recurrent") else "batched"
    config = _on_platform(
        CONFIG_CLASSES[algorithm](),
        env=env,
        env_config=env_config,
        agents=agents,
        module=module,
        shared_policy=shared_policy,
        shield_spec=shield_spec,
        env_runners=env_runners,
        envs_per_runner=envs_per_runner,
        rollout_fragment_length=settings.rollout_fragment_length,
        callbacks=callbacks,
        seed=seed,
        sampler=sampler,
    )
    if algorithm == "mappo":  # RLlib's PPO learner with the lean update (MAA2C's has it built in)
        config = config.learners(learner_class=LeanPPOTorchLearner)
    return config.training(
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


def maddpg_config(
    *,
    env: str,
    env_config: dict[str, Any],
    agents: Sequence[str],
    callbacks: Callable[[], Any] | None,
    shield_spec: str | Path | None = None,
    shared_policy: bool = True,
    seed: int = 0,
    env_runners: int = 2,
    envs_per_runner: int = 8,
    settings: MADDPGSettings | None = None,
    sampler: str | None = None,
) -> MADDPGConfig:
    """MADDPG (:mod:`stlmarl.rllib.maddpg`) on the registered env ``env``, with the shield when
    ``shield_spec`` is given; one module shared by all agents or one per agent. ``sampler``: as
    :func:`mappo_config`'s, None: batched (its env runners sample the stateless actor's categorical)."""
    settings = settings or MADDPGSettings()
    module = RLModuleSpec(module_class=MADDPGModule, model_config={**settings.model, "n_agents": len(agents)})
    config = _on_platform(
        MADDPGConfig(),
        env=env,
        env_config=env_config,
        agents=agents,
        module=module,
        shared_policy=shared_policy,
        shield_spec=shield_spec,
        env_runners=env_runners,
        envs_per_runner=envs_per_runner,
        rollout_fragment_length=settings.rollout_fragment_length,
        callbacks=callbacks,
        seed=seed,
        sampler=sampler or "batched",
    )
    mapping = _share if shared_policy else _own
    return config.training(agent_modules={str(agent): mapping(agent) for agent in agents}, **settings.training_kwargs())


def algorithm_config(algorithm: str, *, settings: Any, sampler: str | None = None, **common: Any):
    """The RLlib config of ``algorithm`` (a name of :data:`stlmarl.methods.ALGORITHMS`) with its
    ``settings`` (``PPOSettings`` or ``MADDPGSettings``, its group's) and ``common``, the
    keywords every builder takes (env, agents, callbacks, shield, runners, seed). ``sampler``:
    :func:`mappo_config`'s."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm: one of {sorted(ALGORITHMS)}, got {algorithm!r}")
    if ALGORITHMS[algorithm].settings == "maddpg":
        return maddpg_config(**common, settings=settings, sampler=sampler)
    return mappo_config(**common, settings=settings, algorithm=algorithm, sampler=sampler)


def _on_platform(
    config: Any,
    *,
    env: str,
    env_config: dict[str, Any],
    agents: Sequence[str],
    module: RLModuleSpec,
    shared_policy: bool,
    shield_spec: str | Path | None,
    env_runners: int,
    envs_per_runner: int,
    rollout_fragment_length: int | str,
    callbacks: Callable[[], Any] | None,
    seed: int,
    sampler: str,
) -> Any:
    """What every algorithm shares: the env, the policies, the module, the env runners (with the
    shield connector; ``sampler`` ``"batched"``: :class:`BatchedEnvRunner`), fault tolerance,
    callbacks (None: RLlib's, which leave the env's reward as it is) and the seed."""
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {list(SAMPLERS)}, got {sampler!r}")
    if sampler == "batched" and module.model_config.get("recurrent"):
        raise ValueError(
            f"sampler='batched' runs stateless modules only; this module is recurrent "
            f"({module.model_config['recurrent']!r}): use sampler='rllib'"
        )
    policies = [SHARED_POLICY] if shared_policy else [str(a) for a in agents]
    return (
        config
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
            rollout_fragment_length=rollout_fragment_length,
            env_to_module_connector=(shield_connector(shield_spec) if shield_spec is not None else None),
            env_runner_cls=BatchedEnvRunner if sampler == "batched" else None,
        )
        .fault_tolerance(
            restart_failed_env_runners=True,
            max_num_env_runner_restarts=MAX_RESTARTS,
            delay_between_env_runner_restarts_s=RESTART_DELAY_S,
            num_consecutive_env_runner_failures_tolerance=CONSECUTIVE_FAILURES,
        )
        .callbacks(callbacks_class=callbacks or RLlibCallback)
        .debugging(seed=seed)
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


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
