"""The sub-envs' batch (:class:`stlmarl.rllib.env.AdapterBatch` over :mod:`envs.mpe.batched`)
against each :class:`ParallelEnvAdapter` stepping itself: the same results, wrapping included."""

from __future__ import annotations

import numpy as np

from envs.mpe import simple_coordination2
from stlmarl.rllib.env import ParallelEnvAdapter, adapter_batch
from tests.envs.test_mpe_batched import pairs


def test_the_adapter_batch_gives_each_adapters_step():
    batched, alone = pairs("simple_coordination2", 3, seed=7, max_cycles=4)
    ours = [ParallelEnvAdapter(env) for env in batched]
    theirs = [ParallelEnvAdapter(env) for env in alone]
    for k, (mine, twin) in enumerate(zip(ours, theirs, strict=True)):
        mine.reset(seed=k)
        twin.reset(seed=k)
    group = adapter_batch(ours)
    assert group is not None
    rng = np.random.default_rng(1)
    for episode in range(2):
        for _ in range(4):
            actions = [{a: int(rng.integers(5)) for a in adapter.possible_agents} for adapter in ours]
            got = group.step(actions)
            for e, adapter in enumerate(theirs):
                expected = adapter.step(actions[e])
                assert_same_observations(got[e][0], expected[0])
                assert got[e][1:] == expected[1:]
                assert ours[e].agents == adapter.agents
        assert all(adapter.agents == [] for adapter in ours)  # truncated together after max_cycles
        if episode == 0:  # the batch's reset, unseeded, as RLlib resets a finished sub-env
            for (observations, infos), adapter, mine in zip(group.reset([0, 1, 2, 3]), theirs, ours, strict=True):
                expected_observations, expected_infos = adapter.reset()
                assert_same_observations(observations, expected_observations)
                assert infos == expected_infos
                assert mine.agents == adapter.agents
                assert_same_observations(mine.last_observations, adapter.last_observations)


def assert_same_observations(got: dict, expected: dict) -> None:
    assert got.keys() == expected.keys()
    for agent, obs in expected.items():
        for key, value in obs.items():
            np.testing.assert_array_equal(got[agent][key], value, err_msg=key)
            assert got[agent][key].dtype == value.dtype


def test_envs_that_do_not_batch_step_one_by_one():
    # the batched runner falls back on each sub-env's own step: other classes, the mpe2 backend, a refusal
    mixed = [ParallelEnvAdapter(simple_coordination2.parallel_env(N=3, local_ratio=r)) for r in (0.5, 0.2)]
    for adapter in mixed:
        adapter.reset(seed=0)
    assert adapter_batch(mixed) is None
    assert adapter_batch([ParallelEnvAdapter(simple_coordination2.parallel_env(backend="mpe2"))]) is None
