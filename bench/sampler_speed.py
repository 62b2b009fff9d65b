"""The batched sampler against RLlib's env runner, side by side in one process
(``python -m bench.training_throughput --compare sampler``).

For Traffic-jam, Traffic-jam Expansion (6 agents) and Simple Coordination II (MAPPO, STL
reward + shield, the MLP module, ``jobs.train``'s defaults: 2 env runners x 8 envs, 1024 env
steps per iteration, 5 epochs of minibatches of 256):

1. end to end: both trainings built in one Ray (4 logical CPUs: each has 2 env runners; the
   iterations alternate, so one training samples at a time on the 2 cores), one warm-up
   iteration each, then ``iterations`` rounds timed around ``algo.train()``; prints
   ``batched / rllib sampler, env steps per second (<scenario>): X.XXx``;
2. sampling alone: ``EnvRunner.sample`` on a local runner of each kind, alternating calls;
3. the batched iteration's split: the learner (timed around ``learner_group.update`` in 1.), and
   per env step on a local batched runner the env step, the shield pass, the STL reward
   callback, the policy's forward pass and the rest (episode bookkeeping: RLlib's episodes,
   the loop);
4. the learner against its torch floor: the same number of minibatch updates of the same
   module on rows of the same shapes (actor and critic forward, PPO's clipped loss, backward,
   Adam step), outside RLlib, per 1000 env steps;
5. for the particle scenario, MADDPG end to end as in 1. (``jobs.train``'s MADDPG settings:
   fragments of 25 env steps per sub-env, one update every 100 env steps, here from the first
   iteration on), printing ``batched / rllib sampler, env steps per second (<scenario>,
   maddpg): X.XXx``.
"""

from __future__ import annotations

import time

import numpy as np
import ray
import torch

from callbacks.stl import stl_callbacks
from envs.scenarios import get_scenario
from jobs.run_config import TrainConfig
from stlmarl.local_ray import start_local_ray
from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env
from stlmarl.rllib.algorithms import maddpg_config
from stlmarl.rllib.settings import MADDPGSettings

SCENARIOS = ("traffic_jam", "traffic_jam_expansion", "simple_coordination2")


def sampler_config(
    scenario_name: str, sampler: str, *, env_runners: int, envs_per_runner: int, batch: int, algorithm: str = "mappo"
):
    """MAPPO (or MADDPG, with ``jobs.train``'s MADDPG settings but updates from the first
    iteration on) with the STL reward and the shield on ``scenario_name``, on ``sampler``."""
    scenario = get_scenario(scenario_name)
    agents = scenario.make_env().possible_agents
    env = f"{scenario_name}_sampler_bench"
    register_scenario_env(env, scenario.make_env)
    common = {
        "env": env,
        "env_config": {"run_seed": 0},
        "agents": agents,
        "callbacks": stl_callbacks(scenario.spec_path, reward="stl"),
        "shield_spec": scenario.spec_path,
        "env_runners": env_runners,
        "envs_per_runner": envs_per_runner,
        "sampler": sampler,
    }
    if algorithm == "maddpg":
        return maddpg_config(**common, settings=MADDPGSettings(learning_starts=0))
    return mappo_config(**common, settings=PPOSettings(train_batch_size=batch))


def end_to_end(
    scenario: str, *, iterations: int, batch: int, envs_per_runner: int, env_runners: int, algorithm: str = "mappo"
) -> dict:
    """Env steps/s of each sampler's whole training loop, and the batched one's learner seconds
    per iteration."""
    from bench.timing import LEARNER_SECONDS, timed_rounds

    variants = {
        sampler: sampler_config(
            scenario,
            sampler,
            env_runners=env_runners,
            envs_per_runner=envs_per_runner,
            batch=batch,
            algorithm=algorithm,
        )
        for sampler in ("batched", "rllib")
    }
    start_local_ray(num_cpus=2 * max(1, env_runners), log_to_driver=False)
    steps, agent_steps, seconds, _ = timed_rounds(variants, iterations)
    ray.shutdown()
    rates = {name: steps[name] / seconds[name] for name in variants}
    for name in variants:
        print(f"  {name:8s} {steps[name]:7d} env steps in {seconds[name]:7.2f} s: {rates[name]:7.1f} env steps/s")
    label = scenario if algorithm == "mappo" else f"{scenario}, {algorithm}"
    print(f"batched / rllib sampler, env steps per second ({label}): {rates['batched'] / rates['rllib']:.2f}x")
    return {
        "rates": rates,
        "learner_per_iteration": LEARNER_SECONDS["batched"] / iterations,
        "seconds_per_iteration": seconds["batched"] / iterations,
        "steps_per_iteration": steps["batched"] / iterations,
        "agent_steps_per_iteration": agent_steps["batched"] / iterations,
    }


def sampling_alone(scenario: str, *, envs_per_runner: int, steps: int = 2000, rounds: int = 3) -> dict[str, float]:
    """``EnvRunner.sample`` env steps/s of a local runner of each kind, alternating calls, and
    the batched runner's seconds per env step in its parts."""
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    from stlmarl.rllib.batched_runner import BatchedEnvRunner

    def config(sampler):
        return sampler_config(scenario, sampler, env_runners=0, envs_per_runner=envs_per_runner, batch=1024)

    start_local_ray(log_to_driver=False)
    runners = {
        "batched": BatchedEnvRunner(config=config("batched")),
        "rllib": MultiAgentEnvRunner(config=config("rllib")),
    }
    parts = _timed_parts(runners["batched"])
    for runner in runners.values():
        runner.sample(num_timesteps=steps // 4)
    seconds = dict.fromkeys(runners, 0.0)
    for key in parts:
        parts[key] = 0.0
    for _ in range(rounds):
        for name, runner in runners.items():
            start = time.perf_counter()
            runner.sample(num_timesteps=steps)
            seconds[name] += time.perf_counter() - start
    for runner in runners.values():
        runner.stop()
    ray.shutdown()
    rates = {name: rounds * steps / value for name, value in seconds.items()}
    print(
        f"  sampling alone (EnvRunner.sample, {envs_per_runner} envs): batched {rates['batched']:.0f}, "
        f"rllib {rates['rllib']:.0f} env steps/s: {rates['batched'] / rates['rllib']:.2f}x (target >= 8x)"
    )
    per_step = {key: value / (rounds * steps) for key, value in parts.items()}
    per_step["episode bookkeeping and the loop"] = seconds["batched"] / (rounds * steps) - sum(per_step.values())
    return per_step


def _timed_parts(runner) -> dict[str, float]:
    """Wrap the batched runner's parts (on this instance) to add up their seconds."""
    from bench.timing import add_time

    spent = {"env step": 0.0, "shield": 0.0, "STL reward callback": 0.0, "policy forward": 0.0}
    add_time(runner, "_step_envs", spent, "env step")
    add_time(runner, "_masks", spent, "shield")
    add_time(runner, "_forward", spent, "policy forward")
    for callbacks in runner._callbacks:
        for hook in ("on_episode_start", "on_episode_step", "on_episode_end"):
            add_time(callbacks, hook, spent, "STL reward callback")
    return spent


def torch_floor(scenario: str, *, rows: int, settings: PPOSettings | None = None, repeats: int = 3) -> float:
    """Seconds per iteration of PPO's minibatch updates done in plain torch on
    :class:`~stlmarl.rllib.mappo.MaskedActorCritic`'s networks: ``num_epochs`` passes over
    ``rows`` agent rows (an iteration's agent steps) in minibatches of ``minibatch_size`` rows
    (RLlib's minibatches count rows per module), each the actor and critic forward, the clipped
    surrogate, value and entropy loss, backward, gradient clipping and an Adam step."""
    from stlmarl.rllib.mappo import DEFAULTS, mlp

    settings = settings or PPOSettings()
    env = get_scenario(scenario).make_env()
    agent = env.possible_agents[0]
    n_obs, n_actions = env.observation_space(agent).shape[0], env.action_space(agent).n
    n_state = env.state_space.shape[0] + len(env.possible_agents)
    minibatch = settings.minibatch_size
    hidden = (tuple(DEFAULTS["actor_hidden"]), tuple(DEFAULTS["critic_hidden"]))
    actor = mlp(n_obs, hidden[0], n_actions, DEFAULTS["activation"], 0.01)
    critic = mlp(n_state, hidden[1], 1, DEFAULTS["activation"], 1.0)
    optimizer = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=settings.lr)
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(rows, n_obs)), dtype=torch.float32)
    state = torch.as_tensor(rng.normal(size=(rows, n_state)), dtype=torch.float32)
    mask = torch.ones(rows, n_actions)
    actions = torch.as_tensor(rng.integers(0, n_actions, rows))
    old_logp, advantages, targets = (torch.as_tensor(rng.normal(size=rows), dtype=torch.float32) for _ in range(3))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(settings.num_epochs):
            for first in range(0, rows, minibatch):
                part = slice(first, first + minibatch)
                logits = actor(obs[part]) + torch.clamp(torch.log(mask[part]), min=-3.4e38)
                dist = torch.distributions.Categorical(logits=logits)
                ratio = torch.exp(dist.log_prob(actions[part]) - old_logp[part])
                surrogate = torch.min(
                    ratio * advantages[part],
                    torch.clamp(ratio, 1 - settings.clip_param, 1 + settings.clip_param) * advantages[part],
                )
                value_loss = (critic(state[part]).squeeze(-1) - targets[part]).pow(2)
                loss = -(
                    surrogate - settings.vf_loss_coeff * value_loss + settings.entropy_coeff * dist.entropy()
                ).mean()
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], settings.grad_clip)
                optimizer.step()
        best = min(best, time.perf_counter() - start)
    return best


def compare_sampler(*, iterations: int, batch: int, envs_per_runner: int, scenarios: list[str] | None = None) -> None:
    unknown = sorted(set(scenarios or ()) - set(SCENARIOS))
    if unknown:
        raise SystemExit(f"--scenarios: unknown {unknown}; known: {', '.join(SCENARIOS)}")
    env_runners = TrainConfig.env_runners
    print(f"sampler: {env_runners} env runners x {envs_per_runner} envs, {batch} env steps per iteration")
    for scenario in scenarios or SCENARIOS:
        print(scenario)
        run = end_to_end(
            scenario, iterations=iterations, batch=batch, envs_per_runner=envs_per_runner, env_runners=env_runners
        )
        parts = sampling_alone(scenario, envs_per_runner=envs_per_runner)
        per_iteration, steps = run["seconds_per_iteration"], run["steps_per_iteration"]
        print(f"  the batched iteration: {per_iteration:.2f} s for {steps:.0f} env steps")
        learner = run["learner_per_iteration"]
        print(f"    {'learner':34s} {learner:6.3f} s  {learner / per_iteration:6.1%}")
        for name, value in parts.items():  # the sampling parts, per env step on one local runner
            print(f"    {name:34s} {value * 1e6:6.0f} us per env step (sampling alone, one runner)")
        floor = torch_floor(scenario, rows=round(run["agent_steps_per_iteration"]))
        print(
            f"  learner {learner / steps * 1000:.3f} s per 1000 env steps, torch floor {floor / steps * 1000:.3f} s: "
            f"{learner / floor:.2f}x (target <= 2x)"
        )
        if scenario.startswith("simple_"):  # MADDPG samples on the batched sampler too
            print(f"{scenario}, maddpg")
            end_to_end(
                scenario,
                iterations=iterations,
                batch=batch,
                envs_per_runner=envs_per_runner,
                env_runners=env_runners,
                algorithm="maddpg",
            )
