"""A scenario's own episode metrics are declared once (``envs.scenarios.Scenario.metrics``) and
every consumer reads the declaration: the scorer, the progress line, the learning curves, the
evaluation's summary and the report. A new metric is added in that one place."""

from __future__ import annotations

import dataclasses

from envs.scenarios import SCENARIOS, EpisodeMetric, get_scenario
from jobs import evaluate, report
from jobs import train as train_job
from stlmarl.metrics import EpisodeScore
from stlmarl.stl import load_spec


def parking(monkeypatch) -> object:
    """Traffic-jam as a scenario whose only own metric is a new one, ``parked`` (a flag)."""
    metric = EpisodeMetric("parked", "parked (share of agents at the end)", "parked", flag="parked")
    scenario = dataclasses.replace(get_scenario("traffic_jam"), name="parking", metrics=(metric,))
    monkeypatch.setitem(SCENARIOS, "parking", scenario)
    return scenario


def test_a_new_scenario_metric_is_read_from_its_declaration_everywhere(monkeypatch):
    scenario = parking(monkeypatch)
    assert scenario.flags == ("parked",)
    spec = load_spec(scenario.spec_path)
    score = EpisodeScore(spec, ["agent_0"], flags=scenario.flags)
    signals = dict.fromkeys(spec.signal_names, 1.0)
    score.start({"agent_0": {"stl_signals": signals}})
    score.step({"agent_0": {"stl_signals": signals, "parked": True}}, ended=["agent_0"])
    assert score.summary()["parked"] == 1.0
    line = train_job._progress(1, 256, 1024, {"train/parked": 0.5, "train/stl_return": -3.0}, 2.0, scenario=scenario)
    assert "parked 50%" in line
    assert "arrival" not in line  # Traffic-jam's own metric is not this scenario's
    assert train_job.headline(scenario) == ("train/parked", "parked (share of agents at the end)")
    assert report.curve_metrics("parking") == ("train/stl_return", "train/parked", "train/safety_rate")
    assert "parked 0.50" in evaluate._summary({"eval/parked": 0.5, "eval/stl_return": -3.0}, "parking")


def test_the_shipped_scenarios_declare_what_their_infos_carry():
    for name in ("simple_coordination2", "simple_spread2"):
        scenario = get_scenario(name)
        assert [m.name for m in scenario.metrics] == ["visited_first", "covered_second"]
        env = scenario.make_env()
        _, infos = env.reset(seed=0)
        assert all(set(scenario.flags) <= set(info) for info in infos.values())
    assert [m.name for m in get_scenario("traffic_jam").metrics] == ["arrival_rate"]
    assert report.curve_metrics("a_user_scenario") == ("train/stl_return", "train/safety_rate")  # none declared
