"""The compiled MPE step against mpe2's parallel env, in lockstep over seeded episodes."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.compiled import CompiledParallelEnv

MODULES = {"simple_coordination2": simple_coordination2, "simple_spread2": simple_spread2}


def lockstep(module, *, seeds, n_agents: int = 3, crowd: bool = False, **config):
    """Both backends over the same seeds and random actions; yields (reference, compiled, step
    results of each) after every reset and step. ``crowd``: actions that push every agent toward
    the centre (contacts)."""
    reference = module.parallel_env(N=n_agents, backend="mpe2", **config)
    compiled = module.parallel_env(N=n_agents, backend="compiled", **config)
    assert isinstance(compiled, CompiledParallelEnv)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        yield reference, compiled, reference.reset(seed=seed), compiled.reset(seed=seed)
        while reference.agents:
            if crowd:
                pos = {
                    a: o[2:4]
                    for a, o in zip(reference.possible_agents, reference.state().reshape(n_agents, -1), strict=True)
                }
                actions = {
                    a: (2 if p[0] < 0 else 1) if rng.random() < 0.5 else (4 if p[1] < 0 else 3) for a, p in pos.items()
                }
            else:
                actions = {a: int(rng.integers(5)) for a in reference.agents}
            yield reference, compiled, reference.step(actions), compiled.step(actions)


def assert_same_step(expected: tuple, got: tuple) -> None:
    for k, (e, g) in enumerate(zip(expected, got, strict=True)):
        assert list(e) == list(g), f"part {k}: agents differ"
        for agent in e:
            if isinstance(e[agent], np.ndarray):
                assert g[agent].dtype == e[agent].dtype
                np.testing.assert_allclose(g[agent], e[agent], rtol=0, atol=1e-9)
            elif isinstance(e[agent], dict):  # infos: exact but for the signals' last bits
                assert g[agent].keys() == e[agent].keys()
                for key, value in e[agent].items():
                    if key in ("stl_signals", "counterfactual"):
                        assert value.keys() == g[agent][key].keys()
                        np.testing.assert_allclose(
                            list(g[agent][key].values()), list(value.values()), rtol=0, atol=1e-9
                        )
                    else:
                        assert g[agent][key] == value, key
            else:
                assert g[agent] == pytest.approx(e[agent], abs=1e-9), (k, agent)


@pytest.mark.parametrize("name", sorted(MODULES))
@pytest.mark.parametrize("crowd", [False, True], ids=["random", "crowded"])
def test_the_compiled_step_is_mpe2s(name, crowd):
    contacts = 0
    for reference, compiled, expected, got in lockstep(MODULES[name], seeds=range(12), crowd=crowd):
        assert_same_step(expected, got)
        assert reference.agents == compiled.agents
        np.testing.assert_allclose(compiled.state(), reference.state(), rtol=0, atol=1e-9)
        for a, b in zip(reference.unwrapped.world.agents, compiled.raw.world.agents, strict=True):
            np.testing.assert_allclose(b.state.p_pos, a.state.p_pos, rtol=0, atol=1e-9)
            np.testing.assert_allclose(b.state.p_vel, a.state.p_vel, rtol=0, atol=1e-9)
        if len(expected) == 5:
            contacts += sum(info["collision"] for info in expected[4].values())
    if crowd:
        assert contacts > 20, f"only {contacts} agent-steps in contact: the contact force went untested"


def test_the_compiled_env_keeps_pettingzoos_api_and_seeds():
    parallel_api_test(simple_coordination2.parallel_env(N=3), num_cycles=60)
    parallel_seed_test(lambda: simple_spread2.parallel_env(N=3))


def test_bad_backend_and_bad_actions_are_named():
    with pytest.raises(
        ValueError, match=r"simple_coordination2\.backend: must be one of \['compiled', 'mpe2'\], got 'gpu'"
    ):
        simple_coordination2.parallel_env(backend="gpu")
    env = simple_coordination2.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must be in \[0, 5\)"):
        env.step({"agent_0": 7, "agent_1": 0, "agent_2": 0})
    with pytest.raises(KeyError, match="agent_2"):
        env.step({"agent_0": 0, "agent_1": 0})
