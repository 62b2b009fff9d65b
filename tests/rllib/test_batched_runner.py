"""The batched sampler against RLlib's own env runner: same seeds, same module, greedy actions
(so the same actions), the same episodes, step by step; and a training on it."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

from envs.scenarios import get_scenario
from stlmarl.metrics import SHIELD_KEY
from stlmarl.rllib import ACTION_MASK
from stlmarl.rllib.batched_runner import BatchedEnvRunner

from .tiny import small_config

MPE = get_scenario("simple_coordination2")
SPREAD = get_scenario("simple_spread2")
THROTTLE = 7  # Traffic-jam: target speed up by 4 m/s


def maddpg_small_config(*, sampler: str, scenario, shield: bool, envs_per_runner: int, **_):
    """MADDPG on ``scenario`` with the STL reward (and the shield), local env runner only."""
    from callbacks.stl import stl_callbacks
    from stlmarl.rllib import register_scenario_env
    from stlmarl.rllib.algorithms import maddpg_config

    register_scenario_env(f"{scenario.name}_maddpg_test", scenario.make_env)
    return maddpg_config(
        env=f"{scenario.name}_maddpg_test",
        env_config={"run_seed": 0},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=stl_callbacks(scenario.spec_path, reward="stl"),
        shield_spec=scenario.spec_path if shield else None,
        env_runners=0,
        envs_per_runner=envs_per_runner,
        sampler=sampler,
    )


def runners(*, drive: int | None = None, maddpg: bool = False, **config):
    """RLlib's runner and ours on one config (MAPPO's, or with ``maddpg`` MADDPG's), ours with
    the other's module weights; ``drive``: the actor's output bias favours that action (a greedy
    untrained actor otherwise picks one action that keeps every car where it is)."""
    build = maddpg_small_config if maddpg else small_config
    reference = MultiAgentEnvRunner(config=build(sampler="rllib", **config))
    batched = BatchedEnvRunner(config=build(sampler="batched", **config))
    if drive is not None:
        for module in reference.module.values():
            last = [layer for layer in module.actor.modules() if isinstance(layer, torch.nn.Linear)][-1]
            with torch.no_grad():
                last.bias[drive] += 4.0
    batched.module.set_state(reference.module.get_state())
    return reference, batched


def agent_record(chunks: list) -> dict[str, list]:
    """One agent's whole episode from its chunks (in order): every observation key, actions,
    rewards, infos, extra model outputs and the done flags."""
    record = defaultdict(list)
    for k, chunk in enumerate(chunks):
        n = len(chunk)
        last = k == len(chunks) - 1
        observations = chunk.get_observations(slice(0, n + 1 if last else n))
        for key, values in observations.items():
            record[f"obs/{key}"].extend(np.asarray(values))
        record["actions"].extend(np.asarray(chunk.get_actions()).tolist())
        record["rewards"].extend(np.asarray(chunk.get_rewards()).tolist())
        record["infos"].extend(chunk.get_infos(slice(0, n + 1 if last else n)))
        for key in (Columns.ACTION_DIST_INPUTS, Columns.ACTION_LOGP):
            record[key].extend(np.asarray(chunk.get_extra_model_outputs(key)))
    record["terminated"], record["truncated"] = [chunks[-1].is_terminated], [chunks[-1].is_truncated]
    return dict(record)


def whole_episodes(runner, *, calls: int, steps: int) -> dict[bytes, dict]:
    """The episodes that ended within ``calls`` sample calls of ``steps`` env steps (greedy),
    stitched from their chunks, keyed by their first observation: per agent, its record; the
    shield's tally and the STL score's summary."""
    chunks = defaultdict(list)
    for _ in range(calls):
        for episode in runner.sample(num_timesteps=steps, explore=False):
            chunks[episode.id_].append(episode)
    out = {}
    for parts in chunks.values():
        if not parts[-1].is_done:
            continue
        agents = sorted({a for part in parts for a in part.agent_episodes})
        record = {a: agent_record([p.agent_episodes[a] for p in parts if a in p.agent_episodes]) for a in agents}
        last = parts[-1]
        tally = last.custom_data.get(SHIELD_KEY)
        record["shield"] = None if tally is None else (tally.interventions, tally.fallbacks, tally.removed)
        record["score"] = last.custom_data["stl_score"].summary()
        key = np.asarray(record[agents[0]]["obs/observation"][0]).tobytes()
        out[key] = record
    return out


def assert_same(reference: dict, ours: dict) -> None:
    for agent, record in reference.items():
        if agent in ("shield", "score"):
            assert ours[agent] == record, agent
            continue
        for key, values in record.items():
            if key in (Columns.ACTION_DIST_INPUTS, Columns.ACTION_LOGP):
                np.testing.assert_allclose(np.asarray(ours[agent][key]), np.asarray(values), rtol=1e-5, atol=1e-5)
            elif key.startswith("obs/"):
                np.testing.assert_array_equal(np.asarray(ours[agent][key]), np.asarray(values), err_msg=key)
            else:
                assert ours[agent][key] == values, (agent, key)


@pytest.mark.parametrize(
    "config",
    [
        pytest.param({"shield": True, "drive": THROTTLE}, id="traffic_jam-shield"),
        pytest.param({"shield": False, "reward": "baseline", "drive": THROTTLE}, id="traffic_jam-no-shield"),
        pytest.param({"shield": True, "scenario": MPE}, id="simple_coordination2-shield"),
        pytest.param({"shield": False, "scenario": SPREAD}, id="simple_spread2-no-shield"),
        pytest.param({"shield": True, "scenario": MPE, "maddpg": True}, id="simple_coordination2-maddpg-shield"),
    ],
)
def test_the_batched_sampler_gives_rllibs_episodes(ray_session, config):
    reference, batched = runners(envs_per_runner=3, **config)
    try:
        expected = whole_episodes(reference, calls=6, steps=150)
        got = whole_episodes(batched, calls=6, steps=150)
        # the particle worlds step as one batch (envs.mpe.batched); Traffic-jam's sub-envs each step themselves
        assert (batched._batch is not None) == ("scenario" in config)
    finally:
        reference.stop()
        batched.stop()
    # greedy and seeded: both runners end the same episodes (each sub-env's stream), no more, no less
    assert expected.keys() == got.keys()
    common = expected.keys()
    assert len(common) >= 3, f"too few whole episodes: {len(common)}"
    lengths = set()
    for key in common:
        assert_same(expected[key], got[key])
        lengths |= {len(r["actions"]) for a, r in expected[key].items() if a not in ("shield", "score")}
    if "drive" in config:
        assert len(lengths) > 1, "every agent's episode had the same length: agents ending apart went untested"
    if config.get("shield"):
        masks = np.concatenate(
            [
                r["obs/" + ACTION_MASK]
                for e in expected.values()
                for a, r in e.items()
                if "obs/" + ACTION_MASK in (r or {})
            ]
        )
        assert (masks == 0).any(), "the shield removed nothing: the masks went untested"


def test_a_recurrent_module_is_refused_with_the_way_out():
    with pytest.raises(ValueError, match=r"sampler='batched' runs stateless modules only.*use sampler='rllib'"):
        small_config(sampler="batched", model={"recurrent": "gru", "max_seq_len": 20})
    with pytest.raises(ValueError, match=r"sampler must be one of \['batched', 'rllib'\], got 'fast'"):
        small_config(sampler="fast")
    assert small_config(model={"recurrent": "gru", "max_seq_len": 20}).env_runner_cls is None  # RLlib's own
    assert small_config().env_runner_cls is BatchedEnvRunner
