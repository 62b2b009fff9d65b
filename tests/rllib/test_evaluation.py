"""Greedy and sampled evaluation actions: both obey the shield's mask; sampling follows the policy;
the evaluation's score pays the at_end formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from envs.mpe import simple_coordination2
from envs.specs import spec_path
from stlmarl.metrics import EpisodeScore
from stlmarl.rllib import ACTION_MASK, OBSERVATION, STATE
from stlmarl.rllib.algorithms import SHARED_POLICY
from stlmarl.rllib.evaluation import EVAL_SEED_BASE, evaluate, greedy_actions, random_policy, sampled_actions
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


def test_evaluation_pays_the_at_end_formulas_at_the_last_step():
    """Simple Coordination II pays cover_second at the episode's last step: the evaluation's STL
    return is the step rewards plus that term, as the training callback writes them."""
    spec = load_spec(spec_path("simple_coordination2"))
    result = evaluate(
        random_policy(5, seed=3), simple_coordination2.parallel_env, spec, episodes=2, record_episode=None
    )
    act = random_policy(5, seed=3)
    for k, episode in enumerate(result.episodes):
        env = simple_coordination2.parallel_env()
        observations, infos = env.reset(seed=EVAL_SEED_BASE + k)
        score, end_terms = EpisodeScore(spec, env.possible_agents), 0.0
        score.start(infos)
        while env.agents:
            actions = act({a: {OBSERVATION: o} for a, o in observations.items()})
            observations, _, terminations, truncations, infos = env.step(actions)
            ended = [a for a in infos if terminations[a] or truncations[a]]
            score.step(infos, ended)
            if ended:
                end_terms += float(np.sum(spec.end_reward(score.window.score()[1])))
        assert episode["stl_return"] == pytest.approx(score.summary()["stl_return"], rel=1e-12)
        assert end_terms < -1.0  # a random policy seldom covers: the end term weighs in
