"""Tiny RLlib configurations on Traffic-jam for tests."""

from __future__ import annotations

from callbacks.stl import stl_callbacks
from envs.scenarios import get_scenario
from stlmarl.rllib import PPOSettings, mappo_config, register_scenario_env

SCENARIO = get_scenario("traffic_jam")
AGENTS = [f"agent_{i}" for i in range(3)]
ENV_NAME = "traffic_jam_test"


def small_config(
    *,
    shield: bool = True,
    reward: str = "stl",
    env_runners: int = 0,
    envs_per_runner: int = 2,
    model: dict | None = None,
    spec=None,
    scenario=SCENARIO,
    **kw,
):
    """A tiny MAPPO config on Traffic-jam (batch 256, 2 epochs) for fast tests; ``model``: the
    module's model_config; ``spec``: the STL spec file of the reward (default: the scenario's);
    ``scenario``: another scenario of three agents (``envs.scenarios``)."""
    env_name = ENV_NAME if scenario is SCENARIO else f"{scenario.name}_test"
    register_scenario_env(env_name, scenario.make_env)
    settings = PPOSettings(train_batch_size=256, minibatch_size=128, num_epochs=2, model=dict(model or {}))
    return mappo_config(
        env=env_name,
        env_config={"run_seed": kw.pop("run_seed", 0)},
        agents=AGENTS,
        callbacks=stl_callbacks(spec or scenario.spec_path, reward=reward, flags=scenario.flags),
        shield_spec=scenario.spec_path if shield else None,
        env_runners=env_runners,
        envs_per_runner=envs_per_runner,
        settings=settings,
        **kw,
    )
