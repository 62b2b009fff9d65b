"""Greedy and sampled evaluation actions: both obey the shield's mask; sampling follows the policy;
the evaluation's score pays the at_end formulas."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
import yaml
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModule
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from envs.mpe import simple_coordination2
from envs.scenarios import get_scenario
from envs.specs import spec_path
from stlmarl.rllib import ACTION_MASK, OBSERVATION, STATE
from stlmarl.rllib.algorithms import SHARED_POLICY
from stlmarl.rllib.env import ParallelEnvAdapter
from stlmarl.rllib.evaluation import ModulePolicy, evaluate, greedy_actions, random_policy, sampled_actions
from stlmarl.rllib.mappo import MaskedActorCritic
from stlmarl.stl import load_spec

from .test_mappo import module


def observations(mask: list[float]) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    return {
        "agent_0": {
            OBSERVATION: rng.uniform(-1, 1, 5).astype(np.float32),
            STATE: rng.uniform(-1, 1, 7).astype(np.float32),
            ACTION_MASK: np.array(mask, dtype=np.float32),
        }
    }


def policy_probabilities(modules, obs) -> np.ndarray:
    batch = {k: torch.as_tensor(v[None]) for k, v in obs["agent_0"].items()}
    with torch.no_grad():
        logits = modules[SHARED_POLICY].forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
    return torch.softmax(logits.double(), dim=-1)[0].numpy()


def test_sampled_actions_follow_the_masked_policy_and_greedy_takes_its_mode():
    torch.manual_seed(0)
    modules = {SHARED_POLICY: module()}
    obs = observations([1.0, 0.0, 1.0, 1.0])
    p = policy_probabilities(modules, obs)
    assert p[1] == 0.0
    rng = np.random.default_rng(1)
    draws = np.array([sampled_actions(modules, obs, rng)["agent_0"] for _ in range(4000)])
    assert not (draws == 1).any()  # a masked action is never drawn
    counts = np.bincount(draws, minlength=4) / draws.size
    np.testing.assert_allclose(counts, p, atol=0.03)  # 4,000 draws: sd <= 0.008
    assert greedy_actions(modules, obs)["agent_0"] == int(np.argmax(p))
    only = observations([0.0, 0.0, 0.0, 1.0])
    assert {sampled_actions(modules, only, rng)["agent_0"] for _ in range(50)} == {3}


def test_evaluation_pays_at_end_formulas_at_the_last_step():
    """Simple Coordination II's cover_second paid at_end, as progress (the shipped spec) or every
    step: on the same episodes of one random policy, at_end and progress give the same STL return
    (the same total, paid at the last step or as it accrues), every_step another."""
    data = yaml.safe_load(spec_path("simple_coordination2").read_text())
    cover = next(f for f in data["formulas"] if f["name"] == "cover_second")
    assert cover["paid"] == "progress"
    returns = {}
    for paid in ("at_end", "progress", "every_step"):
        cover["paid"] = paid
        result = evaluate(
            random_policy(5, seed=3),
            simple_coordination2.parallel_env,
            load_spec(data),
            episodes=2,
            record_episode=None,
        )
        returns[paid] = np.array([episode["stl_return"] for episode in result.episodes])
    np.testing.assert_allclose(returns["at_end"], returns["progress"], rtol=1e-9)
    assert not np.allclose(returns["every_step"], returns["at_end"], atol=1.0)


def traffic_jam_modules(drive: int) -> MultiRLModule:
    """An untrained shared MaskedActorCritic for Traffic-jam whose actor favours action ``drive``
    (so cars move, meet the shield and end their episodes at different steps)."""
    scenario = get_scenario("traffic_jam")
    env = ParallelEnvAdapter(scenario.make_env())
    agent = env.possible_agents[0]
    actions = env.action_spaces[agent]
    space = gym.spaces.Dict(
        {**env.observation_spaces[agent].spaces, ACTION_MASK: gym.spaces.Box(0.0, 1.0, (actions.n,), np.float32)}
    )
    torch.manual_seed(0)
    spec = RLModuleSpec(module_class=MaskedActorCritic, observation_space=space, action_space=actions)
    modules = MultiRLModule(rl_module_specs={SHARED_POLICY: spec})
    last = [layer for layer in modules[SHARED_POLICY].actor.modules() if isinstance(layer, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias[drive] += 3.0
    return modules


def test_modules_evaluate_all_episodes_at_once_as_they_would_one_by_one():
    """A MultiRLModule's episodes run together (one forward pass, one batched shield pass per
    step); greedy, they are the episodes a policy run one episode after the other gets: the same
    summaries, the same recorded frames and robustness."""
    scenario = get_scenario("traffic_jam")
    spec = load_spec(scenario.spec_path)
    modules = traffic_jam_modules(drive=7)  # the fastest throttle: the shield has work
    together = evaluate(modules, scenario.make_env, spec, shield_spec=spec, episodes=4, record_episode=2)
    one_by_one = ModulePolicy(modules)
    alone = evaluate(one_by_one, scenario.make_env, spec, shield_spec=spec, episodes=4, record_episode=2)
    assert together.episodes == alone.episodes
    assert len({e["stl_return"] for e in together.episodes}) == 4  # four different episodes
    assert sum(e["shield/interventions"] for e in together.episodes) > 0
    assert len(together.frames) == len(alone.frames) > 1
    for a, b in zip(together.frames, alone.frames, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(together.robustness) == len(alone.robustness) > 0
    for ours, theirs in zip(together.robustness, alone.robustness, strict=True):
        assert ours.keys() == theirs.keys()
        for name, values in ours.items():
            np.testing.assert_array_equal(values, theirs[name])
