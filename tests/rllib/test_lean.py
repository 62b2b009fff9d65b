"""The lean learner update against RLlib's: the same clip, the same step."""

from __future__ import annotations

import copy

import pytest
import torch
from ray.rllib.utils.torch_utils import clip_gradients

from stlmarl.rllib.lean import clip_by_global_norm


def gradients(scale: float, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    shapes = [(64, 38), (64,), (64, 64), (64,), (8, 64), (8,)]
    return {f"p{k}": scale * torch.randn(shape, generator=generator) for k, shape in enumerate(shapes)}


@pytest.mark.parametrize("scale", [1e-3, 1.0, 50.0])
def test_the_clip_is_rllibs_clip_by_global_norm(scale):
    ours, theirs = gradients(scale), gradients(scale)
    norm = clip_by_global_norm(ours, grad_clip=10.0, grad_clip_by="global_norm")
    expected = clip_gradients(theirs, grad_clip=10.0, grad_clip_by="global_norm")
    torch.testing.assert_close(norm, expected, rtol=1e-6, atol=0)
    for key in ours:
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-6, atol=1e-9)
    clipped = torch.linalg.vector_norm(torch.stack([g.norm() for g in ours.values()]))
    assert clipped <= 10.0 + 1e-4
    if norm > 10.0:
        assert clipped == pytest.approx(10.0, rel=1e-5), "a large gradient was not scaled down to the clip"


def test_other_clips_are_rllibs_own():
    ours, theirs = gradients(5.0), gradients(5.0)
    clip_by_global_norm(ours, grad_clip=0.1, grad_clip_by="value")
    clip_gradients(theirs, grad_clip=0.1, grad_clip_by="value")
    for key in ours:
        torch.testing.assert_close(ours[key], theirs[key])


def test_foreach_adam_takes_the_single_tensor_step():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(38, 64), torch.nn.Tanh(), torch.nn.Linear(64, 8))
    twin = copy.deepcopy(net)
    fast = torch.optim.Adam(net.parameters(), lr=3e-4, foreach=True)
    slow = torch.optim.Adam(twin.parameters(), lr=3e-4, foreach=False)
    x = torch.randn(256, 38)
    for _ in range(5):
        for model, optimizer in ((net, fast), (twin, slow)):
            optimizer.zero_grad()
            model(x).pow(2).mean().backward()
            optimizer.step()
    for a, b in zip(net.parameters(), twin.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


@pytest.fixture(scope="module")
def learner(ray_session):
    from .tiny import small_config

    algo = small_config(shield=False).build_algo()
    yield algo.learner_group._learner
    algo.stop()


def test_mappo_learns_with_the_lean_update(learner):
    from stlmarl.rllib.lean import LeanTorchLearner

    assert isinstance(learner, LeanTorchLearner)
    (optimizer,) = [o for _, o in learner.get_optimizers_for_module("shared")]
    assert optimizer.defaults["foreach"] is True


def test_nan_gradients_go_to_rllibs_handling_and_leave_the_weights_finite(learner):
    params = dict(learner._params)
    before = {pid: p.detach().clone() for pid, p in params.items()}
    grads = {pid: torch.full_like(p, float("nan")) for pid, p in params.items()}
    learner.apply_gradients(grads)  # RLlib's: NaN gradients set to zero, then the step
    for p in params.values():
        assert torch.isfinite(p).all(), "a NaN gradient reached the weights"
    finite = {pid: torch.ones_like(p) for pid, p in params.items()}
    learner.apply_gradients(finite)  # the lean path: a real step
    assert any(not torch.equal(before[pid], p.detach()) for pid, p in params.items())
