"""GAE split by reward term and critic (stlmarl.advantages), against RLlib's own GAE."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ray.rllib.utils.postprocessing.value_predictions import compute_value_targets

from stlmarl.advantages import CRITIC, advantage_parts, explained_variance, gae, variance_shares


def test_gae_by_hand():
    # T = 2, gamma 0.5, lambda 0.5: delta = r + 0.5 V' - V
    rewards, values = np.array([1.0, 2.0]), np.array([4.0, 2.0, 8.0])
    deltas = [1.0 + 0.5 * 2.0 - 4.0, 2.0 + 0.5 * 8.0 - 2.0]  # -2, 4
    np.testing.assert_allclose(gae(rewards, values, 0.5, 0.5), [deltas[0] + 0.25 * deltas[1], deltas[1]])


@settings(max_examples=40, deadline=None)
@given(
    length=st.integers(1, 40),
    terminated=st.booleans(),
    gamma=st.floats(0.5, 1.0),
    lambda_=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_gae_equals_rllibs_within_one_episode(length, terminated, gamma, lambda_, seed):
    rng = np.random.default_rng(seed)
    rewards, values = rng.normal(-2, 1, length), rng.normal(-50, 20, length + 1)
    if terminated:
        values[-1] = 0.0  # no value after a terminal step
    ends = np.zeros(length)
    ends[-1] = 1.0
    # RLlib's episode is elongated by one step (the bootstrap value), truncated there
    targets = compute_value_targets(
        values=values,
        rewards=np.append(rewards, 0.0),
        terminateds=np.append(ends if terminated else np.zeros(length), 0.0),
        truncateds=np.append(np.zeros(length) if terminated else ends, 1.0),
        gamma=gamma,
        lambda_=lambda_,
    )
    np.testing.assert_allclose(gae(rewards, values, gamma, lambda_), (targets - values)[:length], rtol=1e-4, atol=1e-3)


@settings(max_examples=40, deadline=None)
@given(length=st.integers(1, 30), n_terms=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_the_parts_add_up_to_the_advantage_of_the_summed_reward(length, n_terms, seed):
    rng = np.random.default_rng(seed)
    terms = {f"t{k}": rng.normal(0, 3, length) for k in range(n_terms)}
    values = rng.normal(0, 10, length + 1)
    parts = advantage_parts(terms, values, 0.99, 0.95)
    assert set(parts) == {*terms, CRITIC}
    np.testing.assert_allclose(sum(parts.values()), gae(sum(terms.values()), values, 0.99, 0.95), atol=1e-9)
    shares = variance_shares(parts)
    if length > 1:
        assert sum(shares.values()) == pytest.approx(1.0)


def test_a_perfect_critic_leaves_the_advantage_to_the_rewards_noise():
    # reward = constant bias + noise; V = the exact discounted value of the bias: the bias term and
    # the critic cancel, and the noise carries all of the advantage
    rng = np.random.default_rng(0)
    gamma, length = 0.9, 200
    bias, noise = np.full(length, -2.0), rng.normal(0, 0.1, length)
    values = np.append(-2.0 * (1 - gamma ** np.arange(length, 0, -1)) / (1 - gamma), 0.0)
    shares = variance_shares(advantage_parts({"bias": bias, "noise": noise}, values, gamma, 1.0))
    assert shares["noise"] == pytest.approx(1.0, abs=1e-9)
    assert shares["bias"] + shares[CRITIC] == pytest.approx(0.0, abs=1e-9)
    # a critic stuck at 0: the bias's sum carries the advantage, the noise almost none
    stuck = variance_shares(advantage_parts({"bias": bias, "noise": noise}, np.zeros(length + 1), gamma, 1.0))
    assert stuck["bias"] > 0.99
    assert stuck[CRITIC] == 0.0


def test_explained_variance():
    targets = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(targets, targets) == 1.0
    assert explained_variance(targets, np.full(4, 2.5)) == 0.0
    assert explained_variance(targets, -targets) < 0
    assert np.isnan(explained_variance(np.ones(3), np.zeros(3)))


def test_bad_shapes_and_names_are_refused():
    with pytest.raises(ValueError, match=r"rewards must be \[T\] and values \[T \+ 1\], got \[3\] and \[3\]"):
        gae(np.zeros(3), np.zeros(3), 0.9, 0.9)
    with pytest.raises(ValueError, match="may not be named 'critic'"):
        advantage_parts({CRITIC: np.zeros(2)}, np.zeros(3), 0.9, 0.9)
