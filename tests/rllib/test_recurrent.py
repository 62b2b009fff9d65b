"""The GRU option of the masking module: state carried step to step, reset at an episode start,
masking unchanged (also on zero-padded rows), and the critic's state sampled with the actor's."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from stlmarl.rllib import ACTION_MASK, MODELS, OBSERVATION, STATE, MaskedActorCritic
from stlmarl.rllib.algorithms import SHARED_POLICY
from stlmarl.rllib.evaluation import ModulePolicy

from .test_mappo import OBS_SPACE

H = 16


def gru(**kwargs) -> MaskedActorCritic:
    torch.manual_seed(0)
    config = {**MODELS["gru"], "rnn_hidden": H, **kwargs}
    return MaskedActorCritic(observation_space=OBS_SPACE, action_space=gym.spaces.Discrete(4), model_config=config)


def sequence(b: int = 3, t: int = 7, seed: int = 0) -> dict[str, torch.Tensor]:
    """Observations ``[B, T, ...]``; every mask allows at least one action."""
    rng = np.random.default_rng(seed)
    mask = (rng.random((b, t, 4)) < 0.5).astype(np.float32)
    mask[..., 0] = 1.0
    return {
        OBSERVATION: torch.as_tensor(rng.uniform(-1, 1, (b, t, 5)), dtype=torch.float32),
        STATE: torch.as_tensor(rng.uniform(-1, 1, (b, t, 7)), dtype=torch.float32),
        ACTION_MASK: torch.as_tensor(mask),
    }


def initial(m: MaskedActorCritic, b: int) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(np.stack([v] * b)) for k, v in m.get_initial_state().items()}


def test_the_initial_state_is_zeros_per_network_and_mlps_have_none():
    state = gru().get_initial_state()
    assert set(state) == {"actor", "critic"}
    for value in state.values():
        assert isinstance(value, np.ndarray)
        assert value.shape == (H,)
        assert not value.any()
    assert gru().is_stateful()
    assert not MaskedActorCritic(observation_space=OBS_SPACE, action_space=gym.spaces.Discrete(4)).is_stateful()


def test_stepping_one_step_at_a_time_carries_the_state_as_the_sequence_pass_does():
    m, obs = gru(), sequence()
    with torch.no_grad():
        whole = m.forward_train({Columns.OBS: obs, Columns.STATE_IN: initial(m, 3)})[Columns.ACTION_DIST_INPUTS]
        state, steps, critic_states = initial(m, 3), [], []
        for t in range(obs[OBSERVATION].shape[1]):
            critic_states.append(state["critic"])  # the state before step t
            out = m.forward_exploration(
                {Columns.OBS: {k: v[:, t : t + 1] for k, v in obs.items()}, Columns.STATE_IN: state}
            )
            steps.append(out[Columns.ACTION_DIST_INPUTS])
            state = out[Columns.STATE_OUT]
        # the stepped critic state is the one compute_values reaches over the whole sequence
        values = m.compute_values({Columns.OBS: obs, Columns.STATE_IN: initial(m, 3)})
        next_values = m.compute_values(
            {
                Columns.OBS: {k: v[:, -1:] for k, v in obs.items()},
                Columns.STATE_IN: {"critic": critic_states[-1]},
            }
        )
    torch.testing.assert_close(torch.cat(steps, dim=1), whole, rtol=0, atol=1e-6)
    assert values.shape == (3, 7)
    torch.testing.assert_close(next_values[:, 0], values[:, -1], rtol=0, atol=1e-6)
    assert not torch.equal(state["actor"], initial(m, 3)["actor"])


def test_the_state_changes_the_action_distribution():
    m, obs = gru(), sequence(t=1)
    with torch.no_grad():
        zero = m.forward_inference({Columns.OBS: obs, Columns.STATE_IN: initial(m, 3)})[Columns.ACTION_DIST_INPUTS]
        other = {k: torch.ones_like(v) for k, v in initial(m, 3).items()}
        moved = m.forward_inference({Columns.OBS: obs, Columns.STATE_IN: other})[Columns.ACTION_DIST_INPUTS]
    allowed = obs[ACTION_MASK].bool()
    assert (zero[allowed] - moved[allowed]).abs().max() > 1e-4


def test_masking_holds_with_a_time_axis_and_zero_padded_rows_stay_finite():
    m, obs = gru(), sequence()
    obs[ACTION_MASK][:, 5:] = 0.0  # zero padding after a sequence ends: all-zero masks
    batch = {Columns.OBS: obs, Columns.STATE_IN: initial(m, 3)}
    logits = m.forward_train(batch)[Columns.ACTION_DIST_INPUTS]
    probs = torch.softmax(logits[:, :5], -1)
    assert float(probs[~obs[ACTION_MASK][:, :5].bool()].max().detach()) == 0.0
    dist = torch.distributions.Categorical(logits=logits)
    logp, entropy = dist.log_prob(torch.zeros(3, 7, dtype=torch.long)), dist.entropy()
    assert torch.isfinite(logp).all()
    assert torch.isfinite(entropy).all()
    valid = torch.zeros(3, 7, dtype=torch.bool)
    valid[:, :5] = True
    loss = -(logp[valid]).mean() - entropy[valid].mean() + m.compute_values(batch)[valid].pow(2).mean()
    loss.backward()
    grads = [p.grad for p in m.parameters() if p.grad is not None]
    assert grads
    assert all(torch.isfinite(g).all() for g in grads)


def test_an_inference_only_gru_keeps_its_critic_and_matches_the_learner_module():
    full = gru()
    runner = MaskedActorCritic(
        observation_space=OBS_SPACE,
        action_space=gym.spaces.Discrete(4),
        model_config={**MODELS["gru"], "rnn_hidden": H},
        inference_only=True,
    )
    assert hasattr(runner, "critic")
    runner.set_state(full.get_state(inference_only=True))
    batch = {Columns.OBS: sequence(t=1), Columns.STATE_IN: initial(full, 3)}
    with torch.no_grad():
        a, b = full.forward_exploration(batch), runner.forward_exploration(batch)
    torch.testing.assert_close(a[Columns.ACTION_DIST_INPUTS], b[Columns.ACTION_DIST_INPUTS], rtol=0, atol=0)
    for key in ("actor", "critic"):
        torch.testing.assert_close(a[Columns.STATE_OUT][key], b[Columns.STATE_OUT][key], rtol=0, atol=0)


def test_evaluation_carries_each_agents_state_and_resets_it():
    m, obs = gru(), sequence(b=2, t=4)
    per_step = [{f"agent_{i}": {k: v[i, t].numpy() for k, v in obs.items()} for i in range(2)} for t in range(4)]
    policy = ModulePolicy({SHARED_POLICY: m})
    first = [policy.logits(step) for step in per_step]
    with torch.no_grad():
        whole = m.forward_inference({Columns.OBS: obs, Columns.STATE_IN: initial(m, 2)})[Columns.ACTION_DIST_INPUTS]
    for t, step in enumerate(first):
        for i in range(2):
            np.testing.assert_allclose(step[f"agent_{i}"], whole[i, t].double().numpy(), atol=1e-6)
    policy.reset()  # a new episode starts from the initial state again
    np.testing.assert_allclose(policy.logits(per_step[0])["agent_0"], first[0]["agent_0"], atol=0)
    assert not np.allclose(policy.logits(per_step[0])["agent_0"], first[0]["agent_0"], atol=1e-7)


def test_bad_recurrent_value_names_the_key():
    with pytest.raises(ValueError, match="recurrent"):
        gru(recurrent="lstm")
