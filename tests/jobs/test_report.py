"""jobs.report on a fabricated MLflow store with known numbers."""

from __future__ import annotations

import csv
import time
from types import SimpleNamespace

import numpy as np
import pytest
from mlflow import MlflowClient
from scipy import stats

from jobs import report

# (method, seed) -> final STL return (the agents' total) and per-agent returns
STL = {("stl_guided", 0): 5.0, ("stl_guided", 1): 6.0, ("stl_guided", 2): 7.0, ("stl_guided", 3): 30.0}
STL |= {("mappo", 0): 1.0, ("mappo", 1): 2.0, ("mappo", 2): 8.0}


def log_run(
    client, experiment_id, method, seed, total, *, status="FINISHED", sweep="s1", safety=1.0, env_steps=1000, **tags
):
    tags = {"method": method, "seed": str(seed), "sweep": sweep, **tags}
    run_id = client.create_run(experiment_id, tags=tags).info.run_id
    client.log_param(run_id, "env_steps", str(env_steps))
    # the headline is the horizon return; the per-episode one is 100 above it, so that a table or an
    # estimate that read the wrong one would show it
    metrics = {"eval/stl_return_horizon": total, "eval/stl_return": total + 100.0, "eval/safety_rate": safety}
    metrics |= {"eval/arrival_rate": 0.5, "eval/task_satisfaction": 0.75, "eval/safety_satisfaction": safety}
    metrics["eval_stochastic/stl_return_horizon"] = total - 1.0  # the sampled evaluation: 1 below the greedy one
    metrics["eval_stochastic/stl_return"] = total + 99.0
    if tags.get("scenario") == "simple_spread2":
        metrics |= {"eval/visited_first": 0.9, "eval/covered_second": 0.4}
    metrics |= {f"eval/stl_return_horizon/agent_{i}": total * (i + 1) / 6 for i in range(3)}  # 1/6, 2/6, 3/6
    metrics |= {f"eval/stl_return/agent_{i}": 100.0 + total * (i + 1) / 6 for i in range(3)}
    metrics["eval/shield/interventions"] = 10.0 * seed
    for key, value in metrics.items():
        client.log_metric(run_id, key, value, step=1000)
    for step in (0, 500, 1000):
        client.log_metric(run_id, "train/stl_return", total * step / 1000, step=step)
        client.log_metric(run_id, "train/safety_rate", 1.0, step=step)
    client.set_terminated(run_id, status=status)
    time.sleep(0.002)  # distinct start times: the latest run of a (method, seed) wins
    return run_id


@pytest.fixture
def store(tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    client = MlflowClient(uri)
    experiment_id = client.create_experiment("traffic_jam")
    log_run(client, experiment_id, "mappo", 0, -99.0)  # an older duplicate: left out
    for (method, seed), total in STL.items():
        log_run(client, experiment_id, method, seed, total, safety=0.0 if (method, seed) == ("mappo", 2) else 1.0)
    log_run(client, experiment_id, "mappo", 3, 50.0, status="FAILED")  # not finished: left out
    log_run(client, experiment_id, "maa2c", 0, 3.0, sweep="other")  # another sweep
    log_run(client, experiment_id, "stl_maddpg", 0, -4.0, scenario="simple_spread2")  # another table, a paper MPE row
    log_run(client, experiment_id, "maddpg", 0, -6.0, scenario="simple_spread2")  # its baseline (the paper's MPE pair)
    log_run(client, experiment_id, "mappo", 0, 40.0, env_steps=2000)  # another budget: its own row
    return client


def test_scores_keep_the_latest_finished_run_of_each_method_and_seed(store):
    scores, duplicates = report.load_scores(store, "traffic_jam", sweep="s1")
    assert duplicates == 1
    traffic_jam = [s for s in scores if s.scenario == "traffic_jam" and s.env_steps == 1000]
    assert {(s.method, s.seed): s.metrics["eval/stl_return_horizon"] for s in traffic_jam} == STL
    others = [(s.scenario, s.method, s.env_steps) for s in scores if s not in traffic_jam]
    assert others == [
        ("simple_spread2", "maddpg", 1000),
        ("simple_spread2", "stl_maddpg", 1000),
        ("traffic_jam", "mappo", 2000),
    ]
    assert [s.method for s in scores if s.scenario == "traffic_jam"][:3] == ["stl_guided"] * 3  # the paper's order
    everything, _ = report.load_scores(store, "traffic_jam")
    assert {s.method for s in everything} == {"stl_guided", "mappo", "maa2c", "stl_maddpg", "maddpg"}


def test_the_table_against_a_hand_computation(store, tmp_path):
    files = report.write_report(store, "traffic_jam", tmp_path / "out", sweep="s1")
    names = {"table.md", "table.csv", "intervals.csv"}
    assert {f.name for f in files} == names | {f"learning_curves_{s}.png" for s in ("traffic_jam", "simple_spread2")}
    with open(tmp_path / "out" / "table.csv") as f:
        table = list(csv.DictReader(f))
    spreads = {row["method"]: row for row in table if row["scenario"] == "simple_spread2"}
    spread = spreads["stl_maddpg"]
    assert (spread["horizon return (all agents)"], spread["covered second"]) == ("-4.0 ± 0.0", "40.0% ± 0.0%")
    assert spread["per-episode return (all agents)"] == "96.0 ± 0.0"
    assert spread["sampled: horizon return (all agents)"] == "-5.0 ± 0.0"
    assert (spread["task satisfied"], spread["safety satisfied"]) == ("75.0% ± 0.0%", "100.0% ± 0.0%")
    assert spreads["maddpg"]["paper: return"] == "-128.4"
    assert (spread["visited first"], spread["arrival rate"]) == ("90.0% ± 0.0%", "")  # MPE: its stages
    assert spread["paper: return"] == "-120.5"
    rows = {row["method"]: row for row in table if row["scenario"] == "traffic_jam" and row["env steps"] == "1,000"}
    (longer,) = [row for row in table if row["env steps"] == "2,000"]
    assert (longer["method"], longer["seeds"], longer["horizon return agent 1"]) == (
        "mappo",
        "0",
        f"{40 / 6:.1f} ± 0.0",
    )
    mappo = rows["mappo"]
    assert mappo["seeds"] == "0, 1, 2"
    assert (
        mappo["sampled: horizon return (all agents)"] == f"{np.mean([0, 1, 7]):.1f} ± {np.std([0, 1, 7], ddof=1):.1f}"
    )
    agent_3 = np.array([1.0, 2.0, 8.0]) * 3 / 6  # the per-agent returns, agent 3
    assert mappo["horizon return agent 3"] == f"{agent_3.mean():.1f} ± {agent_3.std(ddof=1):.1f}"  # 1.8 ± 1.6
    assert mappo["safety rate"] == f"{200 / 3:.1f}% ± {np.std([100, 100, 0], ddof=1):.1f}%"
    assert mappo["arrival rate"] == "50.0% ± 0.0%"
    assert mappo["shield interventions"] == "10.0 ± 10.0"
    assert mappo["paper: return"] == "1244.1 / 1839.0 / 2245.1"
    assert mappo["paper: safety rate"] == "74%"
    assert rows["stl_guided"]["paper: safety rate"] == "97%"
    assert "| stl_guided | 1,000 | 0, 1, 2, 3 |" in (tmp_path / "out" / "table.md").read_text()


def test_interval_estimates_against_a_hand_computation(store, tmp_path):
    report.write_report(store, "traffic_jam", tmp_path / "out", sweep="s1")
    with open(tmp_path / "out" / "intervals.csv") as f:
        rows = list(csv.DictReader(f))
    assert not [r for r in rows if r["env steps"] == "2,000" and r["statistic"].startswith("P(")]  # no reference there
    everything = rows
    rows = [r for r in rows if r["scenario"] == "traffic_jam" and r["env steps"] == "1,000"]
    iqm = {r["method"]: r for r in rows if r["statistic"] == "IQM horizon STL return"}
    # stl_guided 5, 6, 7, 30: the middle half is 6 and 7; mappo 1, 2, 8: nothing trimmed (3 runs)
    assert float(iqm["stl_guided"]["estimate"]) == pytest.approx(6.5)
    assert float(iqm["mappo"]["estimate"]) == pytest.approx(11 / 3, abs=1e-3)
    (improvement,) = [r for r in rows if r["statistic"].startswith("P(")]
    # pairs (x, y): x in 5, 6, 7, 30 beats y in 1, 2 always, y = 8 only for x = 30: 9/12
    assert improvement["baseline"] == "mappo"
    assert float(improvement["estimate"]) == pytest.approx(9 / 12)
    (spread,) = [r for r in everything if r["scenario"] == "simple_spread2" and r["statistic"].startswith("P(")]
    # maddpg's reference is the STL method on its own algorithm (the paper's MPE pair), not stl_guided
    assert (spread["statistic"], spread["baseline"], spread["estimate"]) == (
        "P(stl_maddpg > baseline)",
        "maddpg",
        "1.000",
    )
    for row in rows:
        low, estimate, high = float(row["ci_low"]), float(row["estimate"]), float(row["ci_high"])
        assert low <= estimate <= high, row
        assert low < high, row  # the seeds differ: a real interval


def test_a_run_logged_before_the_horizon_return_is_scored_by_its_per_episode_return():
    old, new = SimpleNamespace(metrics={"eval/stl_return": -3.0}), SimpleNamespace(metrics={report.HEADLINE: -9.0})
    assert (report.headline(old), report.headline(new)) == (-3.0, -9.0)


def test_runs_scored_on_different_specs_get_no_improvement_probability():
    def run(method, seed, value, digest):
        metrics = {"eval/stl_return": value, report.HEADLINE: value}
        return report.RunScore("traffic_jam", method, 1000, seed, f"{method}{seed}", metrics, spec_digest=digest)

    same = [run("stl_guided", s, 1.0 + s, "a") for s in (0, 1)] + [run("stl_bias0", s, 5.0 + s, "a") for s in (0, 1)]
    other = same[:2] + [run("stl_bias0", s, 5.0 + s, "b") for s in (0, 1)]
    statistics = lambda scores: [row[0] for row in report.interval_rows(scores)[1]]  # noqa: E731
    assert "P(stl_guided > baseline)" in statistics(same)
    assert statistics(other) == ["IQM horizon STL return"] * 2  # each on its own terms: no comparison


def test_estimators_equal_rliables_definitions():
    x = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0])
    middle = np.sort(x)[2:6]  # the 25%-trimmed mean of 8 runs keeps the middle four
    assert report.iqm(x) == pytest.approx(middle.mean())
    assert report.probability_of_improvement(np.array([1.0, 2.0]), np.array([2.0])) == pytest.approx(0.25)
    point, low, high = report.interval(report.iqm, np.array([4.0]))
    assert point == low == high == 4.0  # one seed: no interval


def test_an_unknown_experiment_lists_the_known_ones(store, tmp_path):
    with pytest.raises(SystemExit, match=r"experiments: .*traffic_jam"):
        report.write_report(store, "traffic_jm", tmp_path / "out")
    with pytest.raises(SystemExit, match="tagged sweep='nope'"):
        report.write_report(store, "traffic_jam", tmp_path / "out", sweep="nope")


def test_the_cli_writes_the_report(store, tmp_path, capsys):
    report.main(["--experiment", "traffic_jam", "--sweep", "s1", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert "| method | env steps | seeds | horizon return agent 1 |" in out
    assert "## simple_spread2" in out
    assert (tmp_path / "r" / "learning_curves_traffic_jam.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("method", "present", "reference"),
    [
        ("maddpg", ["stl_maddpg", "maddpg", "stl_guided"], "stl_maddpg"),  # its own algorithm's STL method
        ("maddpg", ["maddpg", "stl_guided"], "stl_guided"),  # absent: the default
        ("maa2c", ["stl_guided", "maa2c"], "stl_guided"),  # the paper's Traffic-jam tables
        ("maa2c", ["maa2c-stl-shield", "maa2c", "stl_guided"], "maa2c-stl-shield"),
        ("mappo_noshield", ["stl_guided", "mappo_noshield"], "stl_guided"),
        ("stl_guided", ["stl_guided", "mappo"], None),  # a reference is no baseline
        ("stl_maddpg", ["stl_maddpg", "stl_guided"], None),
        ("somebody_elses", ["stl_guided"], "stl_guided"),
        ("stl_bias0", ["stl_guided", "mappo", "stl_bias0"], "stl_guided"),  # an experiment file's variant
    ],
)
def test_each_baseline_is_compared_with_the_stl_method_on_its_own_algorithm(method, present, reference):
    assert report.reference_method(method, present) == reference


def hand_bootstrap_width(statistic, *samples: np.ndarray, level: float = 0.95, resamples: int = 20_000) -> float:
    """The width of the percentile bootstrap interval, by hand: every sample resampled with
    replacement on its own, the statistic's ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles."""
    rng = np.random.default_rng(1)
    drawn = [s[rng.integers(0, len(s), size=(resamples, len(s)))] for s in samples]
    low, high = np.quantile(statistic(*drawn, axis=-1), [(1 - level) / 2, (1 + level) / 2])
    return float(high - low)


def test_the_intervals_are_percentile_bootstraps_of_both_samples_at_95_percent():
    """The report's intervals are scipy's percentile bootstrap over every sample at 95% (the same
    call by hand, same seed: equal), and, independently of scipy, as wide as a bootstrap by hand:
    an interval that held the baseline fixed (about 1/sqrt(2) as wide here) or used another level
    (50%: about a third) fails."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(0.3, 1.0, 40), rng.normal(0.0, 1.0, 40)
    for statistic, samples in ((report.iqm, (x,)), (report.probability_of_improvement, (x, y))):
        seed = np.random.default_rng(0)
        expected = stats.bootstrap(
            samples, statistic, n_resamples=2000, confidence_level=0.95, method="percentile", rng=seed
        ).confidence_interval
        point, low, high = report.interval(statistic, *samples)
        assert point == pytest.approx(statistic(*samples))
        assert (low, high) == pytest.approx((expected.low, expected.high))
        assert high - low == pytest.approx(hand_bootstrap_width(statistic, *samples), rel=0.12)
    held = hand_bootstrap_width(lambda a, axis: report.probability_of_improvement(a, y, axis=axis), x)
    both = hand_bootstrap_width(report.probability_of_improvement, x, y)
    assert held < 0.85 * both  # the check above can tell the two apart
