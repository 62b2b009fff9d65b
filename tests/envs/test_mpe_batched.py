"""The batched MPE core against the same envs stepped one by one: equal observations, state,
rewards, truncation, infos and shield scenes, over several episodes with resets; its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.batched import MPEBatch
from envs.mpe.model import spec_with_backup
from envs.scenarios import get_scenario

MODULES = {"simple_coordination2": simple_coordination2, "simple_spread2": simple_spread2}
ENVS = 4


def pairs(name: str, n: int, seed: int, **kw):
    """``ENVS`` envs reset from seeds ``seed + k``, twice: one set for the batch, one stepped alone."""
    made = []
    for _ in range(2):
        envs = [MODULES[name].parallel_env(N=n, **kw) for _ in range(ENVS)]
        for k, env in enumerate(envs):
            env.reset(seed=seed + k)
        made.append(envs)
    return made


def assert_scene_equal(ours, theirs) -> None:
    for field in ("position", "velocity", "normals", "offsets"):
        np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field), err_msg=field)


@pytest.mark.parametrize("name", sorted(MODULES))
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_a_batch_steps_as_its_envs_one_by_one(name, n):
    batched, alone = pairs(name, n, seed=10 * n, max_cycles=7)
    batch = MPEBatch(batched)
    rng = np.random.default_rng(n)
    ends = 0
    for step in range(3 * 7):
        actions = rng.integers(5, size=(ENVS, n))
        out = batch.step(actions)
        for e, env in enumerate(alone):
            obs, rewards, terms, truncs, infos = env.step(
                dict(zip(env.possible_agents, actions[e].tolist(), strict=True))
            )
            np.testing.assert_array_equal(out.observations[e], np.stack(list(obs.values())))
            np.testing.assert_array_equal(out.state[e], env.state())
            assert out.rewards[e].tolist() == list(rewards.values()), (step, e)
            assert not any(terms.values())
            assert bool(out.truncated[e]) == all(truncs.values())
            assert out.infos[e] == infos, (step, e)
            assert_scene_equal(batch.snapshot(e), env.snapshot())
            if out.truncated[e]:
                ends += 1
                batch.end(e)
                assert batched[e].agents == []
                assert env.agents == []
        ended = np.flatnonzero(out.truncated).tolist()
        if ended and ends % (2 * ENVS) == 0:  # a seeded reset of each env, then load
            for e in ended:
                for envs in (batched, alone):
                    envs[e].reset(seed=1000 + step * ENVS + e)
                batch.load(e)
        elif ended:  # the batch's own reset: unseeded, the envs' generators go on
            observations, infos = batch.reset(ended)
            for row, e in enumerate(ended):
                obs, info = alone[e].reset()
                np.testing.assert_array_equal(observations[row], np.stack(list(obs.values())))
                assert infos[row] == info
                assert batched[e].agents == alone[e].agents
        for e in ended:
            assert_scene_equal(batch.snapshot(e), alone[e].snapshot())
        for field in ("position", "normals"):  # the stacked scenes are the envs' own
            stacked = getattr(batch.stacked([2, 0]), field)
            np.testing.assert_array_equal(stacked, np.stack([getattr(alone[e].snapshot(), field) for e in (2, 0)]))
    assert ends == 3 * ENVS


def test_a_batch_under_the_coasting_backup_has_its_envs_scenes(tmp_path):
    spec = spec_with_backup(get_scenario("simple_coordination2").spec_path, "coast", tmp_path)
    batched, alone = pairs("simple_coordination2", 3, seed=5, spec=str(spec))
    batch = MPEBatch(batched)
    assert batch.model.backup == "coast"
    rng = np.random.default_rng(2)
    for _ in range(6):
        actions = rng.integers(5, size=(ENVS, 3))
        out = batch.step(actions)
        for e, env in enumerate(alone):
            env.step(dict(zip(env.possible_agents, actions[e].tolist(), strict=True)))
            assert_scene_equal(batch.snapshot(e), env.snapshot())
            assert out.infos[e] == env.raw.infos  # coast_gap among the signals
            assert "coast_gap" in out.infos[e]["agent_0"]["stl_signals"]


def test_sync_writes_the_scene_back_into_the_env():
    batched, alone = pairs("simple_spread2", 3, seed=3)
    batch = MPEBatch(batched)
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.integers(5, size=(ENVS, 3))
        batch.step(actions)
        for e, env in enumerate(alone):
            env.step(dict(zip(env.possible_agents, actions[e].tolist(), strict=True)))
    before = batched[1].state().copy()
    assert not np.array_equal(before, alone[1].state())  # the batch owns the episode until synced
    batch.sync(1)
    check_synced(batched[1], alone[1], steps=5)
    for _ in range(20):  # the whole episode, then the batch's reset: synced, the new episode's start
        batch.step(np.zeros((ENVS, 3), dtype=int))
        for env in alone:
            env.step(dict.fromkeys(env.possible_agents, 0))
    for e in range(ENVS):
        batch.end(e)
    batch.reset([1])
    alone[1].reset()
    batch.sync(1)
    check_synced(batched[1], alone[1], steps=0)


def check_synced(env, twin, *, steps: int) -> None:
    ours, theirs = env.raw, twin.raw
    np.testing.assert_array_equal(env.state(), twin.state())
    assert ours.infos == theirs.infos
    assert ours.steps == theirs.steps == steps
    for field in ("visited_first", "collided", "visited_without"):
        np.testing.assert_array_equal(getattr(ours.world, field), getattr(theirs.world, field))
    np.testing.assert_array_equal(ours.world.frame.gaps, theirs.world.frame.gaps)


def test_envs_that_do_not_batch_are_refused_by_name():
    with pytest.raises(ValueError, match=r"envs \[1\] differ from env 0"):
        MPEBatch([simple_coordination2.parallel_env(N=3), simple_coordination2.parallel_env(N=3, local_ratio=0.2)])
    with pytest.raises(ValueError, match=r"envs \[1\] differ"):
        MPEBatch([simple_coordination2.parallel_env(N=3), simple_spread2.parallel_env(N=3)])


def test_bad_actions_and_ended_episodes_are_named():
    envs, _ = pairs("simple_coordination2", 3, seed=0, max_cycles=1)
    batch = MPEBatch(envs)
    with pytest.raises(ValueError, match=r"actions must be \[envs, agents\] = \[4, 3\], got \[4, 2\]"):
        batch.step(np.zeros((ENVS, 2), dtype=int))
    with pytest.raises(ValueError, match=r"actions must be in \[0, 5\)"):
        batch.step(np.full((ENVS, 3), 5))
    batch.step(np.zeros((ENVS, 3), dtype=int))
    with pytest.raises(RuntimeError, match=r"envs \[0, 1, 2, 3\] ended: reset them"):
        batch.step(np.zeros((ENVS, 3), dtype=int))
