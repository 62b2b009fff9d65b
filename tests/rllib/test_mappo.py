"""The MAPPO RLModule: masking in every forward pass, the centralized critic, inference-only."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from stlmarl.rllib import ACTION_MASK, OBSERVATION, STATE, MaskedActorCritic

OBS_SPACE = gym.spaces.Dict(
    {
        OBSERVATION: gym.spaces.Box(-1, 1, (5,), np.float32),
        STATE: gym.spaces.Box(-1, 1, (7,), np.float32),
        ACTION_MASK: gym.spaces.Box(0, 1, (4,), np.float32),
    }
)


def module(**kwargs) -> MaskedActorCritic:
    return MaskedActorCritic(
        observation_space=OBS_SPACE, action_space=gym.spaces.Discrete(4), model_config=kwargs or None
    )


def batch(n: int = 6, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    mask = (rng.random((n, 4)) < 0.5).astype(np.float32)
    mask[np.arange(n), rng.integers(0, 4, n)] = 1.0  # at least one allowed
    return {
        Columns.OBS: {
            OBSERVATION: torch.as_tensor(rng.uniform(-1, 1, (n, 5)), dtype=torch.float32),
            STATE: torch.as_tensor(rng.uniform(-1, 1, (n, 7)), dtype=torch.float32),
            ACTION_MASK: torch.as_tensor(mask),
        }
    }


@pytest.mark.parametrize("forward", ["forward_exploration", "forward_inference", "forward_train"])
def test_masked_actions_get_zero_probability_in_every_pass(forward):
    m, b = module(), batch()
    with torch.no_grad():
        logits = getattr(m, forward)(b)[Columns.ACTION_DIST_INPUTS]
    probs = torch.softmax(logits, -1)
    mask = b[Columns.OBS][ACTION_MASK].bool()
    assert float(probs[~mask].max()) == 0.0
    allowed_mass = (probs * mask).sum(-1)  # every row's probability lies on its allowed actions
    assert torch.allclose(allowed_mass, torch.ones_like(allowed_mass))
    assert torch.isfinite(torch.distributions.Categorical(logits=logits).entropy()).all()


def test_without_a_mask_every_action_is_possible():
    m, b = module(), batch()
    del b[Columns.OBS][ACTION_MASK]
    with torch.no_grad():
        probs = torch.softmax(m.forward_inference(b)[Columns.ACTION_DIST_INPUTS], -1)
    assert float(probs.min()) > 0


def test_the_central_critic_reads_the_state_not_the_observation():
    m, b = module(), batch()
    with torch.no_grad():
        v = m.compute_values(b)
        b[Columns.OBS][OBSERVATION] = b[Columns.OBS][OBSERVATION] + 1.0
        assert torch.equal(m.compute_values(b), v)
        b[Columns.OBS][STATE] = b[Columns.OBS][STATE] + 1.0
        assert not torch.allclose(m.compute_values(b), v)
    local = module(central_critic=False)
    with torch.no_grad():
        v = local.compute_values(b)
        b[Columns.OBS][STATE] = b[Columns.OBS][STATE] - 1.0
        assert torch.equal(local.compute_values(b), v)


def test_inference_only_modules_have_no_critic():
    m = MaskedActorCritic(observation_space=OBS_SPACE, action_space=gym.spaces.Discrete(4), inference_only=True)
    assert not hasattr(m, "critic")
    full = module()
    m.set_state(full.get_state(inference_only=True))  # the weights env runners receive
    b = batch()
    with torch.no_grad():
        assert torch.equal(
            m.forward_inference(b)[Columns.ACTION_DIST_INPUTS], full.forward_inference(b)[Columns.ACTION_DIST_INPUTS]
        )


def test_bad_model_config_names_the_key():
    with pytest.raises(ValueError, match="actor_hiden"):
        module(actor_hiden=[8])
    with pytest.raises(ValueError, match="activation"):
        module(activation="gelu")
