"""Greedy and sampled evaluation actions: both obey the shield's mask; sampling follows the policy."""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.core.columns import Columns

from stlmarl.rllib import ACTION_MASK, OBSERVATION, STATE
from stlmarl.rllib.algorithms import SHARED_POLICY
from stlmarl.rllib.evaluation import greedy_actions, sampled_actions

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
