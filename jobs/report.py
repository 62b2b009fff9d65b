"""The paper's tables from MLflow: each method over its seeds, interval estimates, learning curves.

How to run (the store is ``$MLFLOW_TRACKING_URI``, else ``sqlite:///mlflow.db`` here)::

    python -m jobs.report --experiment traffic_jam                # every finished run of it
    python -m jobs.report --experiment traffic_jam --sweep quick  # the runs tagged sweep=quick

One run is one (method, budget, seed): its final greedy evaluation (``eval/...``) is its score; a
seed trained twice counts once (the latest run). Rows are (method, budget in env steps): runs that
differ in other settings belong in different experiments (or sweeps). Written
to ``reports/<name>/`` (``--out``):

- ``table.md`` / ``table.csv``: the paper's layout for the scenario (Traffic-jam: the STL return
  over the horizon per agent and the safety rate; Expansion: the agents' total; MPE: the total),
  mean +- std over seeds, with the paper's own numbers beside ours (its STL reward has another
  scale and bias: compare orderings, not values), the per-episode STL return, the sampled
  evaluation's horizon return (``eval_stochastic/...``, the policy as it acted in training), the
  shares of agents that satisfy every task and every safety formula over their whole episodes,
  arrivals or coverage and shield interventions;
- ``intervals.csv``: per method the interquartile mean (IQM) of the STL return over the horizon
  (:func:`headline`: on which a crash never pays, :mod:`stlmarl.metrics`) over seeds with a
  95% bootstrap interval, and the probability that the STL-guided method improves on each baseline
  (``P(X > Y)``, ties half) with its interval: a baseline's reference is the STL-reward,
  shielded method on its own algorithm where the runs have it (``maddpg``: ``stl_maddpg``, as
  the paper's MPE table), else ``stl_guided`` (the paper's Traffic-jam tables). Estimators as
  rliable's (IQM = 25%-trimmed mean; runs resampled within the one task, percentile
  intervals) computed with ``scipy.stats.bootstrap``: rliable 1.2 needs ``arch<8``, and arch 7.2
  does not import under pandas 3 (mlflow's);
- ``learning_curves.png``: each training metric against env steps, the mean over seeds and a 95%
  bootstrap band, one line per method.

"Safety rate" is the paper's: the share of evaluation episodes with no collision.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mlflow import MlflowClient
from scipy import stats

from envs.scenarios import scenario_metrics
from stlmarl.methods import METHODS, Method, resolve_method
from stlmarl.plots import Curve, curve_panels
from stlmarl.tracking import tracking_uri

REFERENCE = "stl_guided"  # the reference of every baseline whose own algorithm's STL method is absent
#: the paper's tables: scenario -> method -> {"return": per-agent list or a total, "safety_rate"}
PAPER = {
    "traffic_jam": {
        "stl_guided": {"return": [1469.98, 3577.53, 3699.26], "safety_rate": 0.97},
        "mappo": {"return": [1244.12, 1838.96, 2245.07], "safety_rate": 0.74},
        "maa2c": {"return": [1131.51, 1645.80, 2713.19], "safety_rate": 0.88},
        "mappo_noshield": {"return": [853.30, 1241.91, 2102.25], "safety_rate": 0.65},
    },
    "traffic_jam_expansion": {
        "stl_guided": {"return": 31828.34, "safety_rate": 0.90},
        "mappo": {"return": 27617.27, "safety_rate": 0.64},
        "maa2c": {"return": 24169.17, "safety_rate": 0.68},
        "mappo_noshield": {"return": 21409.98, "safety_rate": 0.20},
    },
    # the paper's MPE table: STL-guided MARL on MADDPG against MADDPG on the hand reward
    "simple_coordination2": {"stl_maddpg": {"return": -162.01}, "maddpg": {"return": -169.17}},
    "simple_spread2": {"stl_maddpg": {"return": -120.47}, "maddpg": {"return": -128.36}},
}
PER_AGENT = ("traffic_jam",)  # scenarios whose table shows each agent's return
#: the training metrics of every scenario drawn in the learning curves; a scenario's own
#: (envs.scenarios.Scenario.metrics) come between them, as its table's columns do
CURVES = ("train/stl_return", "train/safety_rate")
#: the metric comparisons rank runs by (:func:`headline`)
HEADLINE = "eval/stl_return_horizon"


def curve_metrics(scenario: str) -> tuple[str, ...]:
    """The metrics ``scenario``'s learning curves draw: the STL return, its own, the safety rate."""
    return (CURVES[0], *(m.logged() for m in scenario_metrics(scenario)), *CURVES[1:])


@dataclass
class RunScore:
    """One finished training: its scenario, method, budget, seed and final metrics."""

    @property
    def cell(self) -> tuple[str, int | None]:
        """A table row: (method, budget)."""
        return self.method, self.env_steps

    scenario: str
    method: str
    env_steps: int | None  # the budget (param env_steps)
    seed: int
    run_id: str
    metrics: dict[str, float]
    curves: dict[str, np.ndarray] = field(default_factory=dict)  # metric -> [points, 2] (env steps, value)
    spec_digest: str = ""  # the spec it was scored on (jobs.run_config.spec_digest; "": not tagged)


def load_scores(client: MlflowClient, experiment: str, sweep: str | None = None) -> tuple[list[RunScore], int]:
    """The finished runs of ``experiment`` (tagged ``sweep`` if given), one per (scenario, method,
    seed): the latest. Returns them and the number of older duplicates left out."""
    found = client.get_experiment_by_name(experiment)
    if found is None:
        known = ", ".join(sorted(e.name for e in client.search_experiments())) or "none"
        raise SystemExit(f"no MLflow experiment {experiment!r} in {tracking_uri()}; experiments: {known}")
    query = "attributes.status = 'FINISHED'" + (f" and tags.sweep = '{sweep}'" if sweep else "")
    runs = client.search_runs([found.experiment_id], filter_string=query, order_by=["attributes.start_time DESC"])
    latest: dict[tuple[str, str, int], RunScore] = {}
    duplicates = 0
    for run in runs:
        tags = run.data.tags
        if "method" not in tags or "seed" not in tags or "eval/stl_return" not in run.data.metrics:
            continue  # not a jobs.train run, or never evaluated
        budget = run.data.params.get("env_steps")
        key = (tags.get("scenario", experiment), tags["method"], int(budget) if budget else None, int(tags["seed"]))
        if key in latest:
            duplicates += 1
            continue
        latest[key] = RunScore(*key, run.info.run_id, dict(run.data.metrics), spec_digest=tags.get("spec_digest", ""))
    for score in latest.values():
        for name in curve_metrics(score.scenario):
            points = client.get_metric_history(score.run_id, name)
            if points:
                score.curves[name] = np.array(sorted((p.step, p.value) for p in points), dtype=float)
    order = lambda s: (s.scenario, _method_order(s.method), s.env_steps or 0, s.seed)  # noqa: E731
    return sorted(latest.values(), key=order), duplicates


def _method_order(method: str) -> tuple[int, str]:
    names = list(METHODS)
    return (names.index(method), "") if method in names else (len(names), method)


def group(scores: Sequence[RunScore], key: str) -> dict[str, list[RunScore]]:
    """``scores`` by their ``key`` attribute (``scenario`` or ``cell``), in order."""
    out: dict[str, list[RunScore]] = {}
    for score in scores:
        out.setdefault(getattr(score, key), []).append(score)
    return out


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% (rliable's ``aggregate_iqm`` for one task)."""
    return stats.trim_mean(values, 0.25, axis=axis)


def probability_of_improvement(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """``P(X > Y)`` over all pairs, ties counting half (rliable's, for one task)."""
    x, y = np.moveaxis(x, axis, -1)[..., :, None], np.moveaxis(y, axis, -1)[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def bootstrap(statistic, *samples: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The one bootstrap of the report: ``statistic`` of ``samples`` (each ``[seeds, ...]``,
    resampled on its own along axis 0) and its 95% percentile interval, elementwise over the
    trailing axes (a point per env step for a band). With a single value per sample, or samples
    without spread, the interval is the point."""
    point = np.asarray(statistic(*samples, axis=0), dtype=float)
    if min(len(s) for s in samples) < 2 or all(np.ptp(s, axis=0).max() == 0 for s in samples):
        return point, point, point
    result = stats.bootstrap(
        samples,
        statistic,
        n_resamples=2000,
        confidence_level=0.95,
        method="percentile",
        paired=False,
        vectorized=True,
        axis=0,
        rng=np.random.default_rng(seed),
    )
    return point, np.asarray(result.confidence_interval.low), np.asarray(result.confidence_interval.high)


def interval(statistic, *samples: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """The point estimate and a 95% percentile bootstrap interval of one number (:func:`bootstrap`)."""
    point, low, high = bootstrap(statistic, *samples, seed=seed)
    return float(point), float(low), float(high)


def _mean_std(values: Sequence[float]) -> str:
    values = np.asarray(values, dtype=float)
    if len(values) == 0 or not np.isfinite(values).all():
        return "-"
    std = values.std(ddof=1) if len(values) > 1 else 0.0
    return f"{values.mean():.1f} ± {std:.1f}"


def _percent_mean_std(shares: Sequence[float]) -> str:
    """Shares in [0, 1] as ``mean% ± std%``."""
    return _mean_std(np.asarray(shares, dtype=float) * 100).replace(" ±", "% ±") + "%"


def _budget(env_steps: int | None) -> str:
    return f"{env_steps:,}" if env_steps else "-"


def table_rows(scenario: str, scores: Sequence[RunScore]) -> tuple[list[str], list[list[str]]]:
    """The paper's layout for ``scenario``: header and rows (one per method)."""
    groups = group(scores, "cell")
    n_agents = max((sum(k.startswith("eval/stl_return/") for k in s.metrics) for s in scores), default=0)
    per_agent = scenario in PER_AGENT and n_agents > 0
    progress = scenario_metrics(scenario)
    paper = PAPER.get(scenario, {})
    header = ["method", "env steps", "seeds"]
    header += (
        [f"horizon return agent {i + 1}" for i in range(n_agents)] if per_agent else ["horizon return (all agents)"]
    )
    header += ["per-episode return (all agents)", "sampled: horizon return (all agents)", "safety rate"]
    header += ["task satisfied", "safety satisfied", *(m.column for m in progress), "shield interventions"]
    header += ["paper: return", "paper: safety rate"]
    rows = []
    for (method, budget), runs in groups.items():

        def metric(key: str, runs: list[RunScore] = runs) -> list[float]:
            return [r.metrics.get(key, math.nan) for r in runs]

        row = [method, _budget(budget), ", ".join(str(r.seed) for r in runs)]
        if per_agent:
            row += [_mean_std(metric(f"{HEADLINE}/agent_{i}")) for i in range(n_agents)]
        else:
            row += [_mean_std(metric(HEADLINE))]
        row += [_mean_std(metric("eval/stl_return")), _mean_std(metric("eval_stochastic/stl_return_horizon"))]
        row += [_percent_mean_std(metric("eval/safety_rate"))]
        row += [_percent_mean_std(metric(f"eval/{role}_satisfaction")) for role in ("task", "safety")]
        row += [_percent_mean_std(metric(m.logged("eval"))) for m in progress]
        row += [_mean_std(metric("eval/shield/interventions"))]
        theirs = paper.get(method, {})
        ret = theirs.get("return")
        row += [" / ".join(f"{v:.1f}" for v in ret) if isinstance(ret, list) else (f"{ret:.1f}" if ret else "-")]
        row += [f"{theirs['safety_rate']:.0%}" if "safety_rate" in theirs else "-"]
        rows.append(row)
    return header, rows


def reference_method(method: str, present: Sequence[str]) -> str | None:
    """The STL-guided method ``method`` is compared with: the STL-reward, shielded cell of its own
    algorithm if ``present`` has it, else :data:`REFERENCE`; None for the reference itself."""
    try:
        own = Method(resolve_method(method).algorithm, "stl", True).name
    except ValueError:  # a method name this version does not know: compare it with the default
        own = REFERENCE
    reference = own if own in present else REFERENCE
    return None if reference == method else reference


def headline(run: RunScore) -> float:
    """A run's score for comparisons: its greedy STL return over the whole horizon
    (``eval/stl_return_horizon``, on which a crash never pays: :mod:`stlmarl.metrics`); a run
    logged before that metric existed: its per-episode STL return."""
    return run.metrics[HEADLINE] if HEADLINE in run.metrics else run.metrics["eval/stl_return"]


def interval_rows(scores: Sequence[RunScore]) -> tuple[list[str], list[list[str]]]:
    """IQM of the horizon STL return per method (:func:`headline`), and P(reference > baseline)
    (:func:`reference_method`), with 95% intervals; no P() between runs scored on different specs
    (an experiment file's variant with a spec of its own: its STL return is on its own terms)."""
    cells = group(scores, "cell")
    groups = {c: np.array([headline(r) for r in runs]) for c, runs in cells.items()}
    specs = {c: {r.spec_digest for r in runs} for c, runs in cells.items()}
    header = ["statistic", "method", "env steps", "baseline", "estimate", "ci_low", "ci_high", "seeds"]
    rows = []
    for (method, budget), values in groups.items():
        point, low, high = interval(iqm, values)
        estimate = [f"{point:.3f}", f"{low:.3f}", f"{high:.3f}"]
        rows.append(["IQM horizon STL return", method, _budget(budget), "", *estimate, str(len(values))])
    for (method, budget), values in groups.items():
        name = reference_method(method, [m for m, b in groups if b == budget])  # the same budget
        reference = groups.get((name, budget))
        if reference is not None and specs[(name, budget)] == specs[(method, budget)]:  # scored on the same terms
            point, low, high = interval(probability_of_improvement, reference, values)
            seeds = f"{len(reference)} vs {len(values)}"
            estimate = [f"{point:.3f}", f"{low:.3f}", f"{high:.3f}"]
            rows.append([f"P({name} > baseline)", name, _budget(budget), method, *estimate, seeds])
    return header, rows


def curve_figure(scores: Sequence[RunScore], path: Path, title: str) -> Path | None:
    """Each training metric against env steps: mean over seeds and a 95% bootstrap band
    (:func:`bootstrap`), one line per (method, budget)."""
    metrics = [m for m in curve_metrics(scores[0].scenario) if any(m in s.curves for s in scores)] if scores else []
    if not metrics:
        return None
    panels = []
    for metric in metrics:
        lines = []
        for (method, budget), runs in group(scores, "cell").items():
            curves = [r.curves[metric] for r in runs if metric in r.curves and len(r.curves[metric]) > 1]
            if not curves:  # a curve needs 2 points: some runs may have none
                continue
            grid = np.linspace(max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves), 60)
            values = np.array([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])  # [seeds, points]
            mean, low, high = bootstrap(np.mean, values)
            band = (low, high) if len(curves) > 1 else None
            lines.append(Curve(grid, mean, f"{method}, {_budget(budget)} (n={len(curves)})", band=band))
        panels.append((metric.removeprefix("train/"), lines))
    return curve_panels(panels, path, title, columns=len(panels))


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows]) + "\n"


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def write_report(client: MlflowClient, experiment: str, out: Path, sweep: str | None = None) -> list[Path]:
    """Write the report of ``experiment`` (its ``sweep`` runs) to ``out``, one table per
    scenario; returns the files."""
    scores, duplicates = load_scores(client, experiment, sweep)
    if not scores:
        where = f" tagged sweep={sweep!r}" if sweep else ""
        raise SystemExit(f"no finished, evaluated jobs.train run in experiment {experiment!r}{where}")
    out.mkdir(parents=True, exist_ok=True)
    title = experiment + (f", sweep {sweep}" if sweep else "")
    text = [f"# {title}\n\nGreedy evaluation after training; mean ± std over seeds.\n"]
    tables: dict[str, list] = {"table.csv": [], "intervals.csv": []}
    scenarios = group(scores, "scenario")
    files = []
    for scenario, runs in scenarios.items():
        header, rows = table_rows(scenario, runs)
        iheader, irows = interval_rows(runs)
        text += [f"## {scenario}\n", markdown(header, rows), markdown(iheader, irows)]
        tables["table.csv"] += [(["scenario", *header], [[scenario, *row] for row in rows])]
        tables["intervals.csv"] += [(["scenario", *iheader], [[scenario, *row] for row in irows])]
        name = "learning_curves.png" if len(scenarios) == 1 else f"learning_curves_{scenario}.png"
        figure = curve_figure(runs, out / name, f"{scenario} ({title})")
        files += [figure] if figure else []
    if duplicates:
        text.append(f"{duplicates} older run(s) of a (method, seed) left out.\n")
    (out / "table.md").write_text("\n".join(text))
    for name, parts in tables.items():  # one CSV over the scenarios (their columns may differ)
        columns = list(dict.fromkeys(c for header, _ in parts for c in header))
        rows = [[dict(zip(header, row, strict=True)).get(c, "") for c in columns] for header, rs in parts for row in rs]
        write_csv(out / name, columns, rows)
    return [out / "table.md", out / "table.csv", out / "intervals.csv", *files]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m jobs.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", required=True, help="an MLflow experiment (jobs.train: the scenario's name)")
    parser.add_argument("--sweep", help="only the runs tagged sweep=<this>")
    parser.add_argument("--out", type=Path, help="default: reports/<sweep or experiment>")
    args = parser.parse_args(argv)
    out = args.out or Path("reports") / (args.sweep or args.experiment)
    files = write_report(MlflowClient(tracking_uri()), args.experiment, out, args.sweep)
    print((out / "table.md").read_text())
    print("written: " + ", ".join(str(f) for f in files))


if __name__ == "__main__":
    main()
