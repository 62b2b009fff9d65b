"""A two-cell experiment file on a tiny budget, for the sweep tests (here and in tests/platform)."""

from __future__ import annotations

from pathlib import Path

TEMPLATE = """\
name: {name}
scenario: simple_coordination2
methods: [stl_guided, mappo]
seeds: [0]
env_steps: {env_steps}
eval_episodes: 1
train: {{env_runners: 1, envs_per_runner: 1, checkpoint_every: {checkpoint_every}, output: {output}}}
ppo: {{train_batch_size: 256, minibatch_size: 128, num_epochs: 1}}
"""


def tiny_experiment(path: Path, name: str, *, checkpoint_every: int, env_steps: int = 256) -> Path:
    """Write ``<path>/<name>.yaml``: Simple Coordination II, STL-guided and MAPPO, seed 0, one
    env runner, 256 env steps per iteration, checkpoints under ``<path>/runs``."""
    file = path / f"{name}.yaml"
    text = TEMPLATE.format(name=name, env_steps=env_steps, checkpoint_every=checkpoint_every, output=path / "runs")
    file.write_text(text)
    return file
