"""The shield connector and the masking module, on a real env runner and RLlib's PPO learner."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchCategorical
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

from stlmarl.metrics import SHIELD_KEY
from stlmarl.rllib import ACTION_MASK, OBSERVATION

from .tiny import small_config


def sampled_agent_episodes(episodes):
    for episode in episodes:
        for agent_episode in episode.agent_episodes.values():
            if len(agent_episode) > 0:
                yield agent_episode


@pytest.fixture(scope="module")
def shielded_episodes(ray_session):
    runner = MultiAgentEnvRunner(config=small_config(shield=True))
    episodes = runner.sample(num_timesteps=600, explore=True)
    runner.stop()
    return episodes


def test_no_masked_action_is_ever_sampled(shielded_episodes):
    removed = checked = 0
    for agent_episode in sampled_agent_episodes(shielded_episodes):
        observations = agent_episode.get_observations(slice(0, len(agent_episode)))
        masks = np.asarray(observations[ACTION_MASK])
        actions = np.asarray(agent_episode.get_actions())
        assert masks.shape == (len(agent_episode), 8)
        assert masks.sum(axis=1).min() >= 1, "a mask allowed nothing"
        assert (masks[np.arange(len(actions)), actions] == 1).all(), "a masked action was sampled"
        removed += int((masks == 0).sum())
        checked += len(actions)
    assert checked > 500
    assert removed > 0, "the shield never removed an action: the test would prove nothing"


def test_final_observations_of_finished_agents_allow_every_action(shielded_episodes):
    finished = 0
    for agent_episode in sampled_agent_episodes(shielded_episodes):
        if agent_episode.is_done:
            finished += 1
            np.testing.assert_array_equal(agent_episode.get_observations(-1)[ACTION_MASK], np.ones(8))
    assert finished > 0


def test_the_shield_is_counted_per_episode(shielded_episodes):
    counted = [ep.custom_data[SHIELD_KEY].interventions for ep in shielded_episodes if SHIELD_KEY in ep.custom_data]
    assert sum(counted) > 0


def test_without_the_shield_observations_have_no_mask(ray_session):
    runner = MultiAgentEnvRunner(config=small_config(shield=False))
    episodes = runner.sample(num_timesteps=50)
    runner.stop()
    for agent_episode in sampled_agent_episodes(episodes):
        assert set(agent_episode.get_observations(0)) == {OBSERVATION, "state"}


@pytest.mark.parametrize("algorithm", ["mappo", "maa2c"])
def test_the_learner_recomputes_the_samplers_log_probs(ray_session, algorithm):
    """The learner pipeline (RLlib's PPO one, or MAA2C's on it: episodes -> batch, GAE) then our
    module's train forward: the log-probabilities of the sampled actions equal those the env
    runner recorded."""
    algo = small_config(shield=True, algorithm=algorithm).build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=300, explore=True)
        learner = algo.learner_group._learner
        batch = learner._learner_connector(
            rl_module=learner.module, batch={}, episodes=episodes, shared_data={}, metrics=learner.metrics
        )
        (module_id,) = batch.keys()
        data = batch[module_id]
        assert ACTION_MASK in data[Columns.OBS]
        with torch.no_grad():
            out = learner.module[module_id].forward_train(data)
        logits = out[Columns.ACTION_DIST_INPUTS]
        logp = TorchCategorical(logits=logits).logp(data[Columns.ACTIONS])
        valid = data["loss_mask"].bool() if "loss_mask" in data else torch.ones_like(logp, dtype=torch.bool)
        np.testing.assert_allclose(logp[valid].numpy(), data[Columns.ACTION_LOGP][valid].numpy(), atol=1e-5)
        masked = data[Columns.OBS][ACTION_MASK] == 0
        assert masked.any()
        probs = torch.softmax(logits, dim=-1)
        assert float(probs[masked].max()) == 0.0, "a masked action has probability > 0 in the learner"
    finally:
        algo.stop()


def test_per_agent_policies_give_each_agent_its_own_module(ray_session):
    runner = MultiAgentEnvRunner(config=small_config(shield=True, shared_policy=False))
    episodes = runner.sample(num_timesteps=40)
    assert sorted(runner.module.keys()) == ["agent_0", "agent_1", "agent_2"]
    runner.stop()
    for episode in episodes:
        for agent, agent_episode in episode.agent_episodes.items():
            assert agent_episode.module_id == agent


def test_shield_corrections_in_training_are_refused_not_ignored():
    with pytest.raises(ValueError, match="shield_correction=True is not supported in training"):
        small_config(shield=True, shield_correction=True)
