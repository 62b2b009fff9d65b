"""A user's scenario, named ``module:attribute``: the tutorial's corridor
(docs/tutorials/add-your-own-scenario.md) is found, checked and refused where it must be."""

from __future__ import annotations

import pytest

from envs.scenarios import SCENARIOS, ScenarioError, get_scenario, scenario_metrics
from jobs.run_config import TrainConfig
from stlmarl.stl import load_spec
from tests.test_docs import SCENARIO_TUTORIAL, blocks


@pytest.fixture
def corridor(tmp_path, monkeypatch):
    """The tutorial's files in a folder on ``sys.path`` (as the working directory is for a job)."""
    for _, title, text in blocks(SCENARIO_TUTORIAL):
        if title:
            (tmp_path / title).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "corridor:SCENARIO"
    import sys

    sys.modules.pop("corridor", None)


def test_a_users_scenario_is_found_by_module_and_attribute(corridor, tmp_path):
    scenario = get_scenario(corridor)
    assert scenario.name == "corridor"
    assert "corridor" not in SCENARIOS  # nothing registered: found by its module
    assert scenario.spec_path == tmp_path / "corridor.yaml"  # a path, not a shipped spec's name
    assert [f.name for f in load_spec(scenario.spec_path).safety] == ["keep_apart"]
    assert [m.name for m in scenario_metrics(corridor)] == ["arrival_rate"]
    env = scenario.make_env(n_agents=2)
    _, infos = env.reset(seed=0)
    assert set(infos["agent_0"]["stl_signals"]) == {"dist_goal", "gap"}


def test_a_scenario_without_a_shield_model_is_refused_for_a_shielded_method(corridor):
    TrainConfig(scenario=corridor, shield=False).validate()
    with pytest.raises(ValueError, match=r"shield: scenario 'corridor:SCENARIO' cannot be shielded"):
        TrainConfig(scenario=corridor, shield=True).validate()


def test_names_that_resolve_to_no_scenario_say_why():
    with pytest.raises(ScenarioError, match="known: simple_coordination2, simple_spread2, traffic_jam, traffic_jam_"):
        get_scenario("carla")
    with pytest.raises(ScenarioError, match="cannot import module 'no_such_module'"):
        get_scenario("no_such_module:SCENARIO")
    with pytest.raises(ScenarioError, match=r"'envs\.scenarios' has tuple, not a Scenario, as 'STAGES'"):
        get_scenario("envs.scenarios:STAGES")
    assert scenario_metrics("no_such_module:SCENARIO") == ()  # a report of a run made elsewhere
    with pytest.raises(ValueError, match="scenario: unknown scenario 'carla'"):
        TrainConfig(scenario="carla").validate()
