"""MAA2C: one gradient step per iteration, A2C's loss by hand, which rows count."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing

from stlmarl.rllib import A2CConfig, A2CTorchLearner
from stlmarl.rllib.a2c import LossMaskedGAE, standardize_over_loss_mask
from stlmarl.rllib.shield_connector import ACTION_MASK

from .tiny import small_config


@pytest.fixture(scope="module")
def a2c(ray_session):
    algo = small_config(shield=True, algorithm="maa2c").build_algo()
    yield algo
    algo.stop()


def optimizer_steps(learner) -> set[int]:
    """The step counts Adam keeps per parameter."""
    steps = set()
    for optimizer in learner._named_optimizers.values():
        for state in optimizer.state.values():
            steps.add(int(state["step"]))
    return steps


def test_each_iteration_is_one_optimizer_step(a2c):
    learner = a2c.learner_group._learner
    assert isinstance(learner, A2CTorchLearner)
    before = optimizer_steps(learner) or {0}
    for _ in range(2):
        a2c.train()
    assert optimizer_steps(learner) == {max(before) + 2}


def tiny_batch(module, valid: list[bool]) -> dict:
    n = len(valid)
    g = torch.Generator().manual_seed(0)
    obs_space = module.observation_space
    mask = torch.ones(n, 8)
    mask[0, 3:] = 0  # row 0 may only keep, change lanes
    return {
        Columns.OBS: {
            "observation": torch.randn(n, obs_space["observation"].shape[0], generator=g),
            "state": torch.randn(n, obs_space["state"].shape[0], generator=g),
            ACTION_MASK: mask,
        },
        Columns.ACTIONS: torch.tensor([1, 4, 7, 0, 3][:n]),
        Postprocessing.ADVANTAGES: torch.tensor([1.5, -0.5, 2.0, -1.0, 7.0][:n]),
        Postprocessing.VALUE_TARGETS: torch.tensor([300.0, -2.0, 0.5, 1.0, -9.0][:n]),  # 300: PPO would clamp it
        Columns.LOSS_MASK: torch.tensor(valid),
    }


def test_the_loss_is_a2cs_by_hand_and_skips_masked_rows(a2c):
    learner = a2c.learner_group._learner
    (module_id,) = learner.module.keys()
    module = learner.module[module_id]
    config = learner.config.get_config_for_module(module_id)
    valid = [True, True, True, True, False]
    batch = tiny_batch(module, valid)
    with torch.no_grad():
        fwd = module.forward_train(batch)
        loss = learner.compute_loss_for_module(module_id=module_id, config=config, batch=batch, fwd_out=fwd)
        dist = torch.distributions.Categorical(logits=fwd[Columns.ACTION_DIST_INPUTS])
        values = module.compute_values(batch)
    logp, entropy = dist.log_prob(batch[Columns.ACTIONS]), dist.entropy()
    c_e = learner.entropy_coeff_schedulers_per_module[module_id].get_current_value()
    rows = (
        -logp * batch[Postprocessing.ADVANTAGES]
        + config.vf_loss_coeff * (values - batch[Postprocessing.VALUE_TARGETS]) ** 2
        - c_e * entropy
    )
    expected = rows[:4].mean()
    assert float(loss) == pytest.approx(float(expected), rel=1e-5)
    assert float((values[0] - 300.0) ** 2) > 1000  # the value error enters unclipped
    changed = tiny_batch(module, valid)
    changed[Postprocessing.ADVANTAGES][4] = 1e6  # the masked row's numbers do not matter
    changed[Postprocessing.VALUE_TARGETS][4] = -1e6
    with torch.no_grad():
        again = learner.compute_loss_for_module(module_id=module_id, config=config, batch=changed, fwd_out=fwd)
    assert float(again) == pytest.approx(float(loss), rel=1e-6)


def test_standardization_counts_only_loss_mask_rows():
    advantages = torch.tensor([1.0, 2.0, 3.0, 1000.0, -50.0])
    mask = torch.tensor([True, True, True, False, False])
    out = standardize_over_loss_mask(advantages, mask)
    expected = (np.array([1.0, 2.0, 3.0]) - 2.0) / np.std([1.0, 2.0, 3.0])
    np.testing.assert_allclose(out[:3].numpy(), expected, rtol=1e-6)
    assert out[3:].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(standardize_over_loss_mask(advantages, None).mean().item(), 0.0, atol=1e-6)


def test_the_learner_pipeline_standardizes_over_real_rows_only(a2c):
    """On sampled episodes through MAA2C's learner connector: RLlib's GAE piece is replaced by
    ours, bootstrap rows (loss_mask False) exist, and the advantages of the real rows have mean 0
    and standard deviation 1 exactly."""
    learner = a2c.learner_group._learner
    pieces = [type(c) for c in learner._learner_connector.connectors]
    assert pieces.count(LossMaskedGAE) == 1
    assert not any(p.__name__ == "GeneralAdvantageEstimation" for p in pieces)
    episodes = a2c.env_runner.sample(num_timesteps=200, explore=True)
    batch = learner._learner_connector(
        rl_module=learner.module, batch={}, episodes=episodes, shared_data={}, metrics=learner.metrics
    )
    (data,) = batch.values()
    valid = data[Columns.LOSS_MASK].bool()
    assert (~valid).any(), "no bootstrap rows: the test would not see them"
    real = data[Postprocessing.ADVANTAGES][valid]
    assert float(real.mean()) == pytest.approx(0.0, abs=1e-5)
    assert float(real.std(unbiased=False)) == pytest.approx(1.0, rel=1e-4)


def test_a2c_refuses_epochs_and_minibatches():
    config = A2CConfig().environment("CartPole-v1").training(num_epochs=3)
    with pytest.raises(ValueError, match="num_epochs must be 1"):
        config.validate()
