"""The batched sampler's numpy inference: the MLP actor's masked logits as torch computes them,
RLlib's categorical distribution on them, greedy near-ties left to torch, and the runner on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchCategorical

from stlmarl.rllib import ACTION_MASK, OBSERVATION
from stlmarl.rllib.batched_runner import BatchedEnvRunner
from stlmarl.rllib.numpy_policy import TIE_GAP, greedy_actions, sample_actions

from .test_mappo import batch, module
from .tiny import small_config


def _numpy_logits(m, b) -> np.ndarray:
    obs = b[Columns.OBS]
    mask = obs.get(ACTION_MASK)
    return m.numpy_actor().logits(obs[OBSERVATION].numpy(), None if mask is None else mask.numpy())


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("masked", [True, False])
def test_the_numpy_actor_gives_the_modules_masked_logits(activation, masked):
    m, b = module(activation=activation, actor_hidden=[16, 8]), batch(n=64, seed=3)
    with torch.no_grad():  # biases start at 0: give them values, so that they are tested too
        for name, p in m.actor.named_parameters():
            if name.endswith("bias"):
                p.uniform_(-0.5, 0.5)
    if not masked:
        del b[Columns.OBS][ACTION_MASK]
    with torch.no_grad():
        expected = m.forward_inference(b)[Columns.ACTION_DIST_INPUTS].numpy()
    got = _numpy_logits(m, b)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)  # masked entries: both FLOAT_MIN
    assert (got.argmax(axis=1) == expected.argmax(axis=1)).all()


def test_the_numpy_actor_sees_a_weight_sync_at_once():
    m, b = module(), batch(n=8)
    actor = m.numpy_actor()
    before = actor.logits(b[Columns.OBS][OBSERVATION].numpy(), None)
    other = module()
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.5)
    m.set_state(other.get_state())  # RLlib's weight sync: parameters copied in place
    after = actor.logits(b[Columns.OBS][OBSERVATION].numpy(), None)
    fresh = m.numpy_actor().logits(b[Columns.OBS][OBSERVATION].numpy(), None)
    assert not np.allclose(before, after)
    np.testing.assert_array_equal(after, fresh)


def test_a_recurrent_module_has_no_numpy_actor():
    assert module(recurrent="gru").numpy_actor() is None


def test_sampled_actions_follow_the_softmax_and_never_a_masked_one():
    logits = np.array([[0.3, -1.0, 1.2, 0.0, -3.4e38], [2.0, -3.4e38, -3.4e38, 0.5, 1.0]], np.float32)
    rows = np.repeat(logits, 20000, axis=0)
    actions, logp = sample_actions(rows, np.random.default_rng(0))
    reference = TorchCategorical(logits=torch.from_numpy(rows))
    np.testing.assert_allclose(logp, reference.logp(torch.from_numpy(actions)).numpy(), atol=1e-6)
    probs = torch.softmax(torch.from_numpy(logits), -1).numpy()
    for r in range(2):
        drawn = actions[r * 20000 : (r + 1) * 20000]
        frequency = np.bincount(drawn, minlength=5) / drawn.size
        assert frequency[probs[r] == 0].sum() == 0
        np.testing.assert_allclose(frequency, probs[r], atol=0.012)  # 4 sigma at p = 0.5


def test_sampling_draws_from_the_generator_given():
    logits = np.zeros((50, 4), np.float32)
    first = sample_actions(logits, np.random.default_rng(7))[0]
    again = sample_actions(logits, np.random.default_rng(7))[0]
    other = sample_actions(logits, np.random.default_rng(8))[0]
    np.testing.assert_array_equal(first, again)
    assert (first != other).any()


def test_greedy_is_the_argmax_with_zero_logp_and_flags_near_ties():
    logits = np.array([[0.1, 0.5, 0.2], [0.4, 0.4 + TIE_GAP / 4, 0.0], [1.0, 1.0 + 2 * TIE_GAP, -1.0]], np.float32)
    actions, logp, close = greedy_actions(logits)
    np.testing.assert_array_equal(actions, [1, 1, 1])
    assert logp.dtype == np.int64  # as RLlib's TorchDeterministic gives
    assert not logp.any()
    np.testing.assert_array_equal(close, [False, True, False])


@pytest.fixture
def runner(ray_session):
    runner = BatchedEnvRunner(config=small_config(sampler="batched", seed=5))
    yield runner
    runner.stop()


def test_the_runner_samples_through_the_numpy_actor(runner, monkeypatch):
    calls = []
    torch_forward = runner._torch_forward
    monkeypatch.setattr(runner, "_torch_forward", lambda *a: calls.append(a) or torch_forward(*a))
    episodes = runner.sample(num_timesteps=60, explore=True)
    assert runner._numpy_actors
    assert not calls
    for episode in episodes:
        for agent_episode in episode.agent_episodes.values():
            actions = np.asarray(agent_episode.get_actions())
            logits = np.asarray(agent_episode.get_extra_model_outputs(Columns.ACTION_DIST_INPUTS))
            logp = np.asarray(agent_episode.get_extra_model_outputs(Columns.ACTION_LOGP))
            masks = np.asarray(agent_episode.get_observations(slice(0, len(agent_episode)))[ACTION_MASK])
            assert masks[np.arange(actions.size), actions].all()  # only allowed actions drawn
            expected = TorchCategorical(logits=torch.from_numpy(logits)).logp(torch.from_numpy(actions))
            np.testing.assert_allclose(logp, expected.numpy(), atol=1e-5)


def test_greedy_near_ties_are_decided_in_torch(runner, monkeypatch):
    for m in runner.module.values():  # every logit 0: every row a tie
        last = [layer for layer in m.actor.modules() if isinstance(layer, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.zero_()
    rows = []
    torch_forward = runner._torch_forward
    monkeypatch.setattr(
        runner, "_torch_forward", lambda mid, members, e: rows.append(len(members)) or torch_forward(mid, members, e)
    )
    episodes = runner.sample(num_timesteps=10, explore=False)
    agent_steps = sum(len(a) for episode in episodes for a in episode.agent_episodes.values())
    assert sum(rows) == agent_steps > 0  # every row went to torch
