"""jobs.advantage_probe: a real run's checkpoints re-run, the advantages split, logged into the run."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from mlflow import MlflowClient

from jobs import advantage_probe
from jobs.run_config import TrainConfig
from jobs.train import train
from stlmarl.advantages import CRITIC, advantage_parts, variance_shares
from stlmarl.stl import load_spec

from .test_train import method_args, store, tiny  # noqa: F401 (store: a fixture)


def test_probe_pools_the_agent_episodes_and_splits_by_role():
    spec = load_spec(TrainConfig().spec_file)  # traffic_jam's: task and safety formulas
    rng = np.random.default_rng(0)
    names = ["bias", *(f.name for f in spec.formulas)]
    records = []
    for length in (5, 9):
        terms = {name: rng.normal(0, 1, length) for name in names}
        records.append((terms, np.append(rng.normal(-20, 5, length), 0.0)))
    result = advantage_probe.probe(records, spec, 0.99, 0.95)
    pooled = {}
    for terms, values in records:
        for name, part in advantage_parts(terms, values, 0.99, 0.95).items():
            pooled.setdefault(name, []).append(part)
    shares = variance_shares({k: np.concatenate(v) for k, v in pooled.items()})
    for name, share in shares.items():
        assert result[f"share/{name}"] == pytest.approx(share)
    assert result["share/task"] == pytest.approx(sum(shares[f.name] for f in spec.task))
    assert result["share/safety"] == pytest.approx(sum(shares[f.name] for f in spec.safety))
    assert sum(shares.values()) == pytest.approx(1.0)
    values = np.concatenate([v[:-1] for _, v in records])
    assert result["value_mean"] == pytest.approx(values.mean())


def test_a_runs_checkpoints_are_probed_and_logged_into_it(ray_session, store, tmp_path, capsys):  # noqa: F811
    run_id = train(tiny(tmp_path, method_args("stl_guided"), eval_episodes=0, checkpoint_every=1))
    config = tiny(tmp_path, method_args("stl_guided"))
    checkpoint = next((tmp_path / "runs").glob("*/checkpoint_00001"))
    records = advantage_probe.record_episodes(checkpoint, config, episodes=1)
    assert len(records) == 3  # one per agent of the episode
    spec = load_spec(config.spec_file)
    for terms, values in records:
        # the STL reward split by formula: exactly what the agent was trained on (no team term)
        assert set(terms) == {"bias", *(f.name for f in spec.formulas)}
        assert len(values) == len(terms["bias"]) + 1
    advantage_probe.main(["--run-id", run_id, "--until", "1000000", "--episodes", "1"])
    out = capsys.readouterr().out
    assert "| stl_guided | 256 |" in out
    client = MlflowClient()
    history = client.get_metric_history(run_id, "probe/share/critic")
    assert [p.step for p in history] == [256]
    shares = [
        client.get_metric_history(run_id, f"probe/share/{name}")[0].value
        for name in ("bias", CRITIC, *(f.name for f in spec.formulas))
    ]
    assert sum(shares) == pytest.approx(1.0)
    assert [a.path for a in client.list_artifacts(run_id, "probe")] == ["probe/advantages.csv"]
    # the hand reward (mappo's) is one term
    baseline = tiny(tmp_path, method_args("mappo"))
    for terms, _ in advantage_probe.record_episodes(checkpoint, baseline, episodes=1):
        assert set(terms) == {advantage_probe.HAND_REWARD}
    # a run whose checkpoints are gone
    shutil.rmtree(checkpoint)
    with pytest.raises(SystemExit, match="no checkpoints in"):
        advantage_probe.main(["--run-id", run_id])


def test_bad_flags_are_refused(capsys):
    for argv, message in (
        (["--until", "10"], "give --run-id (one or more) or --sweep with --experiment"),
        (["--sweep", "s"], "--sweep needs --experiment"),
        (["--run-id", "r", "--episodes", "0"], "--until and --episodes must be > 0"),
    ):
        with pytest.raises(SystemExit) as exit_:
            advantage_probe.main(argv)
        assert exit_.value.code == 2
        assert message in capsys.readouterr().err
