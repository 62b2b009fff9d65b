"""Evaluate a trained checkpoint: greedy or sampled (inference-mode) episodes on held-out seeds.

The policy is the checkpoint's RLModules, run in this process (no Ray needed); the shield, when
on, is the same :class:`stlmarl.shield.Shield` the connector uses; episodes are scored by the
same :class:`stlmarl.metrics.EpisodeScore` as training, so ``eval/...`` and ``train/...`` metrics
compare directly. Seeds: training envs draw from ``SeedSequence`` streams
(:mod:`stlmarl.rllib.env`); evaluation uses ``EVAL_SEED_BASE + k`` for episode ``k``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from pettingzoo import ParallelEnv
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModule

from stlmarl.metrics import EpisodeScore, episode_horizon
from stlmarl.shield import Shield
from stlmarl.stl import Spec

from .algorithms import SHARED_POLICY
from .env import ParallelEnvAdapter
from .shield_connector import ACTION_MASK, agent_rows, env_masks

EVAL_SEED_BASE = 2**31


def module_path(checkpoint: str | Path) -> Path:
    """Where an Algorithm checkpoint keeps its MultiRLModule."""
    path = Path(checkpoint) / "learner_group" / "learner" / "rl_module"
    if not path.is_dir():
        raise FileNotFoundError(f"{checkpoint} is not an algorithm checkpoint (no {path.relative_to(checkpoint)})")
    return path


def load_modules(checkpoint: str | Path) -> MultiRLModule:
    """The checkpoint's MultiRLModule, in eval mode."""
    modules = MultiRLModule.from_checkpoint(str(module_path(checkpoint).resolve()))
    for module in modules.values():
        module.eval()
    return modules


@dataclass
class Evaluation:
    """Per-episode summaries and their means (:meth:`metrics`), and the recorded frames."""

    episodes: list[dict[str, float]] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    #: the recorded episode's robustness per step (:attr:`stlmarl.metrics.EpisodeScore.robustness_history`)
    robustness: list[dict[str, np.ndarray]] = field(default_factory=list)
    agents: list[str] = field(default_factory=list)

    def metrics(self) -> dict[str, float]:
        keys = sorted(set().union(*self.episodes)) if self.episodes else []
        return {k: float(np.mean([e[k] for e in self.episodes if k in e])) for k in keys}


class ModulePolicy:
    """A MultiRLModule as a :data:`Policy`: each agent's module picked by name; greedy (the most
    likely allowed action) or, with an ``rng``, sampled from the masked distribution as the env
    runners sample while training. A recurrent module's state is carried per agent from step to
    step, from its initial state after :meth:`reset` (call it at every episode start). The
    observations' keys are agent names, or ``(episode, agent name)`` pairs for the agents of
    several episodes at once (one forward pass per module for all of them)."""

    def __init__(self, modules: MultiRLModule, *, rng: np.random.Generator | None = None):
        self.modules = modules
        self.rng = rng
        self._states: dict[str, dict[str, torch.Tensor]] = {}

    def reset(self) -> None:
        self._states = {}

    def __call__(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        actions = {}
        for agent, row in self.logits(observations).items():
            if self.rng is None:
                actions[agent] = int(row.argmax())
            else:
                p = np.exp(row - row.max())
                actions[agent] = int(self.rng.choice(row.size, p=p / p.sum()))
        return actions

    def logits(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Each agent's masked action logits (float64); advances recurrent states."""
        out = {}
        shared = SHARED_POLICY in self.modules
        by_module: dict[str, list[str]] = {}
        for agent in observations:  # an agent name, or (episode, agent name) for several episodes
            name = agent[1] if isinstance(agent, tuple) else agent
            by_module.setdefault(SHARED_POLICY if shared else name, []).append(agent)
        with torch.no_grad():
            for module_id, agents in by_module.items():
                module = self.modules[module_id]
                keys = observations[agents[0]].keys()
                obs = {k: torch.as_tensor(np.stack([observations[a][k] for a in agents])) for k in keys}
                if not module.is_stateful():
                    logits = module.forward_inference({Columns.OBS: obs})[Columns.ACTION_DIST_INPUTS]
                else:  # one time step: inputs [B, 1, ...], state [B, H]
                    initial = {k: torch.as_tensor(v) for k, v in module.get_initial_state().items()}
                    states = [self._states.get(a, initial) for a in agents]
                    state_in = {k: torch.stack([s[k] for s in states]) for k in initial}
                    out_ = module.forward_inference(
                        {Columns.OBS: {k: v.unsqueeze(1) for k, v in obs.items()}, Columns.STATE_IN: state_in}
                    )
                    logits = out_[Columns.ACTION_DIST_INPUTS][:, 0]
                    for i, agent in enumerate(agents):
                        self._states[agent] = {k: v[i] for k, v in out_[Columns.STATE_OUT].items()}
                for agent, row in zip(agents, logits.double().numpy(), strict=True):
                    out[agent] = row
        return out


def critic_values(modules: MultiRLModule, agent: str, observations: Sequence[dict[str, np.ndarray]]) -> np.ndarray:
    """The critic's values ``[len(observations)]`` (float64) of ``agent``'s module (the shared one
    if there is one) on a sequence of its observation dicts; MLP modules only (a recurrent
    critic's values depend on its state)."""
    module = modules[SHARED_POLICY if SHARED_POLICY in modules else agent]
    if module.is_stateful():
        raise ValueError("critic_values takes MLP modules; a recurrent critic needs its state")
    keys = [k for k in observations[0] if k != ACTION_MASK]
    batch = {k: torch.as_tensor(np.stack([o[k] for o in observations])) for k in keys}
    with torch.no_grad():
        return module.compute_values({Columns.OBS: batch}).double().numpy()


def greedy_actions(modules: MultiRLModule, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
    """The most likely allowed action of each agent (a recurrent module: at an episode's first step)."""
    return ModulePolicy(modules)(observations)


def sampled_actions(
    modules: MultiRLModule, observations: dict[str, dict[str, np.ndarray]], rng: np.random.Generator
) -> dict[str, int]:
    """Each agent's action drawn from its policy's distribution (masked actions have probability
    0); a recurrent module: at an episode's first step."""
    return ModulePolicy(modules, rng=rng)(observations)


Policy = Callable[[dict[str, dict[str, np.ndarray]]], dict[str, int]]


def random_policy(n_actions: int, seed: int = 0) -> Policy:
    """Uniform over each agent's allowed actions (all actions without a mask): the baseline."""
    rng = np.random.default_rng(seed)

    def act(observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        actions = {}
        for agent, obs in observations.items():
            mask = obs.get(ACTION_MASK)
            allowed = np.flatnonzero(mask) if mask is not None else np.arange(n_actions)
            actions[agent] = int(rng.choice(allowed))
        return actions

    return act


def evaluate(
    policy: Policy | MultiRLModule,
    make_env: Callable[..., ParallelEnv],
    spec: Spec,
    *,
    shield_spec: Spec | None = None,
    episodes: int = 5,
    seed_base: int = EVAL_SEED_BASE,
    record_episode: int | None = 0,
    stochastic: bool = False,
    flags: Sequence[str] = (),
) -> Evaluation:
    """``episodes`` episodes of ``policy``; ``record_episode`` (an index) is rendered to ``frames``;
    ``flags``: the scenario's info flags its episodes report (``envs.scenarios.Scenario.flags``).
    Modules act greedily (the most likely allowed action), or with ``stochastic`` draw from their
    distributions (one generator seeded by ``seed_base``), through :class:`ModulePolicy`: then
    every episode runs at once, one forward pass per module and one batched shield pass per step
    over all episodes still going (:func:`.shield_connector.env_masks`). Any other policy may keep
    state from one episode to the next (a shared generator), so its episodes run one after the
    other, in order; one with a ``reset()`` method is reset at every episode start."""
    result = Evaluation()
    if isinstance(policy, MultiRLModule):
        policy = ModulePolicy(policy, rng=np.random.default_rng(seed_base) if stochastic else None)
        batches = [list(range(episodes))]
    else:
        batches = [[k] for k in range(episodes)]
    for batch in batches:
        _run_episodes(policy, make_env, spec, shield_spec, batch, seed_base, record_episode, result, tuple(flags))
    return result


def _run_episodes(policy, make_env, spec, shield_spec, batch, seed_base, record_episode, result, flags) -> None:  # noqa: PLR0917
    """Episodes ``batch`` (indices) stepped together, into ``result`` (their summaries in order,
    the recorded one's frames and robustness). ``policy`` sees every live agent of every episode
    in one dict, keyed by agent name for one episode, by ``(episode, agent)`` for several (as
    :class:`ModulePolicy` takes them)."""
    envs = [ParallelEnvAdapter(make_env(render_mode="rgb_array") if k == record_episode else make_env()) for k in batch]
    shields = [Shield(shield_spec, env.env.scenario_model()) for env in envs] if shield_spec is not None else None
    scores, observations = [], []
    for k, env in zip(batch, envs, strict=True):
        obs, infos = env.reset(seed=seed_base + k)
        observations.append(obs)
        scores.append(
            EpisodeScore(
                spec,
                env.possible_agents,
                record_robustness=k == record_episode,
                flags=flags,
                horizon=episode_horizon(env.env),  # stl_return_horizon (None: the env does not say)
                record_trace=True,  # satisfaction/<formula> over each agent's whole episode
            )
        )
        scores[-1].start(infos)
    if hasattr(policy, "reset"):
        policy.reset()

    def key(index: int, agent: str):
        return agent if len(batch) == 1 else (index, agent)

    while live := [i for i, env in enumerate(envs) if env.agents]:
        acting = acting_observations(
            None if shields is None else [shields[i] for i in live],
            [envs[i] for i in live],
            [observations[i] for i in live],
        )
        joint = {}
        for (obs, removed, fallbacks), i in zip(acting, live, strict=True):
            if shields is not None:
                scores[i].record_shield(removed, fallbacks)
            if batch[i] == record_episode:
                result.frames.append(envs[i].render())
            joint.update({key(i, a): o for a, o in obs.items()})
        actions = policy(joint)
        for i in live:
            env = envs[i]
            observations[i], _, terminations, truncations, infos = env.step({a: actions[key(i, a)] for a in env.agents})
            scores[i].step(infos, [a for a in infos if terminations.get(a) or truncations.get(a)])
    for k, env, score in zip(batch, envs, scores, strict=True):
        if k == record_episode:
            result.frames.append(env.render())
            result.robustness, result.agents = score.robustness_history, list(env.possible_agents)
        env.close()
    result.episodes.extend(score.summary() for score in scores)


def acting_observations(
    shields: Sequence[Shield] | None, envs: Sequence[ParallelEnvAdapter], observations: Sequence[dict]
) -> list[tuple[dict[str, dict], dict[str, int], dict[str, bool]]]:
    """Per env (its shield, its latest observations): the live agents' observations as the policy
    sees them, with the shield's ``action_mask`` from one batched pass over all the envs
    (:func:`.shield_connector.env_masks`), and the actions it removed and its fallbacks per agent;
    with ``shields`` None the observations as they are and empty tallies."""
    if shields is None:
        return [({a: obs[a] for a in env.agents}, {}, {}) for env, obs in zip(envs, observations, strict=True)]
    mask, fell_back = env_masks(list(shields), [env.env for env in envs])
    out = []
    for row, (env, obs) in enumerate(zip(envs, observations, strict=True)):
        agents = list(env.agents)
        masks, removed, fallbacks = agent_rows(mask[row], fell_back[row], env.possible_agents, agents)
        out.append(({a: {**obs[a], ACTION_MASK: masks[a]} for a in agents}, removed, fallbacks))
    return out


def episode_returns(
    policy: Policy | MultiRLModule,
    make_env: Callable[..., ParallelEnv],
    *,
    episodes: int = 50,
    seed_base: int = EVAL_SEED_BASE,
    stochastic: bool = False,
) -> np.ndarray:
    """Each episode's return on the env's own reward, summed over agents and steps (RLlib's
    ``episode_return``), ``[episodes]``: for envs without STL signals (mpe2's stock tasks)."""
    if isinstance(policy, MultiRLModule):
        policy = ModulePolicy(policy, rng=np.random.default_rng(seed_base) if stochastic else None)
    env = ParallelEnvAdapter(make_env())
    returns = np.zeros(episodes)
    for k in range(episodes):
        observations, _ = env.reset(seed=seed_base + k)
        if hasattr(policy, "reset"):
            policy.reset()
        while env.agents:
            observations, rewards, _, _, _ = env.step(policy({a: observations[a] for a in env.agents}))
            returns[k] += sum(rewards.values())
    env.close()
    return returns


def save_gif(frames: list[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write ``frames`` (H x W x 3 uint8) as an animated GIF."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to save")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
