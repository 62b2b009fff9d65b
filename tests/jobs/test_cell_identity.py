"""A sweep's cell identity (``jobs.sweep.cell_id``) covers what defines the experiment, not
every field of ``TrainConfig``: a new field with a default, or where a run logs, changes no
cell's; the scenario, method, seed, budget, settings and the spec's content do."""

from __future__ import annotations

import dataclasses

import pytest

from envs.specs import spec_path
from jobs.experiment import load_experiment
from jobs.run_config import DEFINING, OPERATIONAL, TrainConfig, read_config
from jobs.sweep import cell_id

from .experiments import tiny_experiment


def with_new_field(name: str = "new_knob", default: int = 3) -> type:
    """``TrainConfig`` as it would be with one more field, with a default (a later version)."""
    return dataclasses.make_dataclass(
        "LaterTrainConfig", [(name, int, dataclasses.field(default=default))], bases=(TrainConfig,)
    )


def cells(tmp_path) -> list[TrainConfig]:
    return load_experiment(tiny_experiment(tmp_path, "tiny", checkpoint_every=1)).cells()


def test_a_new_field_with_its_default_keeps_every_cell_id_and_a_set_one_changes_it(tmp_path):
    later = with_new_field()
    for config in cells(tmp_path):
        values = dataclasses.asdict(config)
        assert cell_id(later(**values)) == cell_id(config)
        assert cell_id(later(**values, new_knob=4)) != cell_id(config)


@pytest.mark.parametrize("change", [{"output": "elsewhere"}, {"experiment": "mine"}, {"checkpoint_every": 7}])
def test_where_a_cell_logs_and_checkpoints_is_not_its_identity(tmp_path, change):
    (config, *_) = cells(tmp_path)
    assert cell_id(dataclasses.replace(config, **change)) == cell_id(config)


@pytest.mark.parametrize(
    "change",
    [
        {"seed": 1},
        {"reward": "baseline"},
        {"shield": False},
        {"algorithm": "maa2c"},
        {"env_steps": 512},
        {"ppo": {"train_batch_size": 256, "minibatch_size": 128, "num_epochs": 2}},
        {"env_config": {"N": 4}},
        {"eval_episodes": 2},
        {"envs_per_runner": 4},  # the layout: other sub-env seeds, other samples
    ],
)
def test_what_defines_the_experiment_is_its_identity(tmp_path, change):
    (config, *_) = cells(tmp_path)
    assert cell_id(dataclasses.replace(config, **change)) != cell_id(config)


def test_the_spec_counts_by_its_content_not_its_path_or_comments(tmp_path):
    (config, *_) = cells(tmp_path)
    text = spec_path(config.scenario).read_text()
    copy = tmp_path / "copy.yaml"
    copy.write_text("# my copy of the scenario's spec\n" + text)
    assert cell_id(dataclasses.replace(config, spec=str(copy))) == cell_id(config)
    assert "\nbias: 0.0\n" in text
    changed = tmp_path / "changed.yaml"
    changed.write_text(text.replace("\nbias: 0.0\n", "\nbias: 1.0\n"))
    assert cell_id(dataclasses.replace(config, spec=str(changed))) != cell_id(config)


def test_the_defining_and_the_operational_fields_are_fields_and_disjoint():
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    assert set(DEFINING) <= names
    assert set(OPERATIONAL) <= names
    assert not set(DEFINING) & set(OPERATIONAL)


def test_a_saved_config_reads_back_without_the_keys_it_does_not_know(tmp_path):
    (config, *_) = cells(tmp_path)
    saved = {**dataclasses.asdict(config), "spec_file": "x.yaml", "agents": ["agent_0"], "from_a_newer_version": 1}
    assert read_config(saved) == config
