"""The Traffic-jam ablations (experiments/traffic_jam_ablations.yaml): each variant changes what
its comment says and nothing else (the last: two changes together), and the sweep's cells are what the file names."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from jobs.experiment import ExperimentError, load_experiment
from stlmarl.stl import load_spec

ROOT = Path(__file__).resolve().parents[2]
ABLATIONS = ROOT / "experiments" / "traffic_jam_ablations.yaml"
SHIPPED = load_spec(ROOT / "envs" / "specs" / "traffic_jam.yaml")


def _comparable(spec) -> dict:
    """A spec's content, its formulas by name with their text (the parsed trees compare by id)."""
    values = dataclasses.asdict(spec) | {"source": "", "description": ""}
    values["formulas"] = {f.name: (f.formula.text, f.weight, f.role, f.clip, f.paid) for f in spec.formulas}
    return values


def _changed(**changes) -> dict:
    values = _comparable(SHIPPED)
    for name, change in changes.items():
        if name in values["formulas"]:
            if change is None:
                del values["formulas"][name]
            else:
                text, weight, role, clip, paid = values["formulas"][name]
                values["formulas"][name] = (text, change.get("weight", weight), role, clip, change.get("paid", paid))
        else:
            values[name] = change
    return values


def tenth() -> dict:
    return {f.name: {"weight": f.weight / 10} for f in SHIPPED.formulas}


@pytest.mark.parametrize(
    ("variant", "expected"),
    [
        ("stl_reach_progress", lambda: _changed(reach_destination={"paid": "progress"})),
        ("stl_no_stop", lambda: _changed(stop_before_narrow_road=None)),
        ("stl_bias0", lambda: _changed(bias=0.0)),
        ("stl_scaled_tenth", lambda: _changed(bias=SHIPPED.bias / 10, **tenth())),
        ("stl_tenth_no_stop", lambda: _changed(bias=SHIPPED.bias / 10, **{**tenth(), "stop_before_narrow_road": None})),
    ],
)
def test_each_variant_spec_changes_one_thing(variant, expected):
    (found,) = [v for v in load_experiment(ABLATIONS).variants if v.name == variant]
    got = _comparable(load_spec(found.spec))
    want = expected()
    assert got["formulas"].keys() == want["formulas"].keys()
    for name, (text, weight, role, clip, paid) in want["formulas"].items():
        assert got["formulas"][name][0] == text
        assert got["formulas"][name][1] == pytest.approx(weight)
        assert got["formulas"][name][2:] == (role, clip, paid)
    assert got["bias"] == pytest.approx(want["bias"])
    rest = {k: v for k, v in got.items() if k not in {"formulas", "bias"}}
    assert rest == {k: v for k, v in want.items() if k not in {"formulas", "bias"}}


def test_the_ablation_cells_are_the_methods_and_the_variants_on_three_seeds():
    experiment = load_experiment(ABLATIONS)
    cells = experiment.cells()
    names = ["stl_guided", "mappo", "stl_reach_progress", "stl_no_stop", "stl_bias0", "stl_scaled_tenth"]
    assert [c.method for c in cells[::3]] == [*names, "stl_low_vf_coeff", "stl_tenth_no_stop"]
    assert {c.seed for c in cells} == {0, 1, 2}
    assert {c.env_steps for c in cells} == {300_000}
    low_vf = [c for c in cells if c.method == "stl_low_vf_coeff"]
    assert all(c.ppo == {"vf_loss_coeff": 0.05} and c.spec == "" for c in low_vf)
    assert all((c.algorithm, c.reward, c.shield) == ("mappo", "stl", True) for c in cells if c.variant)
    assert len({c.identity()["spec"].__repr__() + c.method for c in cells}) == 8  # each variant its own content


BAD_VARIANTS = {
    "unknown method": ("  x: {method: mapo}\n", "variants.x.method", "unknown 'mapo'"),
    "a method's name": ("  mappo: {method: stl_guided}\n", "variants.mappo", "a variant needs a name of its own"),
    "unknown key": ("  x: {method: mappo, lr: 0.1}\n", "variants.x.lr", "unknown key; allowed: method, spec"),
    "bad setting": ("  x: {method: mappo, ppo: {gamma: 2}}\n", "variants.x.ppo.gamma", "must be <= 1, got 2"),
    "no spec file": ("  x: {method: mappo, spec: nowhere.yaml}\n", "variants.x.spec", "cannot read spec file"),
}


@pytest.mark.parametrize("case", BAD_VARIANTS, ids=list(BAD_VARIANTS))
def test_a_bad_variant_is_named_and_located(tmp_path, case):
    text, key, message = BAD_VARIANTS[case]
    path = tmp_path / "bad.yaml"
    path.write_text("scenario: traffic_jam\nmethods: [mappo]\nseeds: [0]\nvariants:\n" + text)
    with pytest.raises(ExperimentError, match=rf"bad.yaml:5:\d+: {re.escape(key)}: .*{re.escape(message)}"):
        load_experiment(path)
