"""A GRU policy on real env runners and RLlib's learner pipeline: agents that arrive at different
steps (ray #60205's setting, in its safe form: an agent leaves when it is done), episodes cut
between sample calls, the learner's sequences started from the states the sampler had."""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch
from pettingzoo import ParallelEnv
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.columns import Columns

from stlmarl.rllib import MODELS, PPOSettings, mappo_config, register_scenario_env
from stlmarl.rllib.algorithms import SHARED_POLICY

from .tiny import small_config

FINISH = (3, 8, 13)  # agent_i terminates after FINISH[i] steps
SEQ = 4  # max_seq_len: shorter than every chunk, so sequences start mid-chunk too


class StaggeredArrivals(ParallelEnv):
    """Three agents with random observations; agent_i terminates after ``FINISH[i]`` steps."""

    metadata: ClassVar[dict] = {"name": "staggered_arrivals_v0"}

    def __init__(self):
        self.possible_agents = [f"agent_{i}" for i in range(3)]
        self.agents: list[str] = []
        self.state_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self._rng = np.random.default_rng(0)
        self._t = 0

    def observation_space(self, agent):
        return gym.spaces.Box(-1, 1, (5,), np.float32)

    def action_space(self, agent):
        return gym.spaces.Discrete(4)

    def state(self):
        return np.array([self._t / 13, self._rng.uniform(-1, 1)], dtype=np.float32)

    def _observations(self):
        return {a: self._rng.uniform(-1, 1, 5).astype(np.float32) for a in self.agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._t, self.agents = 0, list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions):
        self._t += 1
        done = {a: self._t >= FINISH[i] for i, a in enumerate(self.possible_agents) if a in self.agents}
        rewards = {a: float(actions[a] == 0) for a in self.agents}
        observations = self._observations()
        self.agents = [a for a in self.agents if not done[a]]
        return observations, rewards, done, dict.fromkeys(done, False), {a: {} for a in done}


@pytest.fixture(scope="module")
def staggered_algo(ray_session):
    register_scenario_env("staggered_arrivals_test", lambda **kw: StaggeredArrivals())
    settings = PPOSettings(
        train_batch_size=64,
        minibatch_size=32,
        num_epochs=1,
        rollout_fragment_length=10,
        model={**MODELS["gru"], "rnn_hidden": 16, "max_seq_len": SEQ},
    )
    config = mappo_config(
        env="staggered_arrivals_test",
        env_config={"run_seed": 0},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=RLlibCallback,
        env_runners=0,
        envs_per_runner=1,
        settings=settings,
    )
    algo = config.build_algo()
    learner = algo.learner_group._learner
    with torch.no_grad():  # logits large enough that a wrong state shows
        learner.module[SHARED_POLICY].actor.head.weight.mul_(300.0)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)
    yield algo
    algo.stop()


def learner_batch(algo, episodes) -> dict:
    learner = algo.learner_group._learner
    batch = learner._learner_connector(
        rl_module=learner.module, batch={}, episodes=episodes, shared_data={}, metrics=learner.metrics
    )
    return batch[SHARED_POLICY]


def test_the_learner_starts_each_sequence_from_the_samplers_state(staggered_algo):
    algo = staggered_algo
    algo.env_runner.sample(num_timesteps=10, explore=True)  # cuts the first episode at step 10
    episodes = algo.env_runner.sample(num_timesteps=20, explore=True)  # its end, a whole episode, a cut one
    agent_episodes = [e for ep in episodes for e in ep.agent_episodes.values() if len(e) > 0]
    assert any(e.t_started > 0 for e in agent_episodes), "no continued chunk: the test would prove little"
    lengths = {len(e) for ep in episodes for e in ep.agent_episodes.values() if e.is_done}
    assert len(lengths) > 1, "agents did not arrive at different steps"
    data = learner_batch(algo, episodes)
    module = algo.learner_group._learner.module[SHARED_POLICY]
    with torch.no_grad():
        logits = module.forward_train(data)[Columns.ACTION_DIST_INPUTS]
        zeroed = {**data, Columns.STATE_IN: {k: torch.zeros_like(v) for k, v in data[Columns.STATE_IN].items()}}
        stateless = module.forward_train(zeroed)[Columns.ACTION_DIST_INPUTS]
    valid = data[Columns.LOSS_MASK].bool()
    sampled = data[Columns.ACTION_DIST_INPUTS]
    assert logits.shape[1] == SEQ
    torch.testing.assert_close(logits[valid], sampled[valid], rtol=0, atol=1e-4)
    # the check can fail: starting the sequences from zeros instead gives other logits
    assert (stateless[valid] - sampled[valid]).abs().max() > 1e-2
    values = module.compute_values(data)
    assert values.shape == valid.shape
    assert torch.isfinite(values[valid]).all()


@pytest.mark.parametrize("algorithm", ["mappo", "maa2c"])
def test_a_gru_policy_trains_under_the_shield(ray_session, algorithm):
    algo = small_config(shield=True, algorithm=algorithm, model=MODELS["gru"]).build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=200, explore=True)
        data = learner_batch(algo, episodes)
        module = algo.learner_group._learner.module[SHARED_POLICY]
        with torch.no_grad():
            logits = module.forward_train(data)[Columns.ACTION_DIST_INPUTS]
        valid = data[Columns.LOSS_MASK].bool()
        logp = torch.distributions.Categorical(logits=logits).log_prob(data[Columns.ACTIONS])
        np.testing.assert_allclose(logp[valid].numpy(), data[Columns.ACTION_LOGP][valid].numpy(), atol=1e-5)
        assert (~valid).any(), "no zero-padded or bootstrap row: the NaN check would prove little"
        for _ in range(2):
            result = algo.train()
        stats = result["learners"][SHARED_POLICY]
        for key in ("policy_loss", "vf_loss", "entropy"):
            assert np.isfinite(stats[key]), f"{key} = {stats[key]}"
        for param in module.parameters():
            assert torch.isfinite(param).all()
    finally:
        algo.stop()
