"""The shield's masks on recorded Traffic-jam scenes stay what they were when recorded.

A rollout of 8 envs under a random policy that takes only allowed actions (a fixed generator)
passes the shield's batched mask (``env_masks``, the path the batched sampler takes) at every
step; the masks and fallback flags of every step are compared with ``data/shield_masks.npz``.
Any change of what the shield allows shows here, step by step, even one that keeps the
guarantee tests green. A deliberate change of the shield's rules re-records the file::

    .venv/bin/python -m tests.envs.test_shield_recorded_masks
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs.scenarios import get_scenario
from stlmarl.rllib.shield_connector import build_shields, env_masks

RECORDING = Path(__file__).parent / "data" / "shield_masks.npz"
SCENARIOS = ("traffic_jam", "traffic_jam_expansion")
ENVS, STEPS, FIRST_SEED = 8, 80, 1000


def rollout(scenario: str) -> tuple[np.ndarray, np.ndarray]:
    """Masks ``bool [STEPS, ENVS, N, A]`` and fallbacks ``bool [STEPS, ENVS, N]`` of the rollout."""
    made = get_scenario(scenario)
    envs = [made.make_env() for _ in range(ENVS)]
    for index, env in enumerate(envs):
        env.reset(seed=FIRST_SEED + index)
    shields = build_shields(made.spec_path, envs)
    rng = np.random.default_rng(7)
    masks, fallbacks = [], []
    for _ in range(STEPS):
        mask, fell_back = env_masks(shields, envs)
        masks.append(mask.copy())
        fallbacks.append(fell_back.copy())
        for index, env in enumerate(envs):
            rows = {agent: mask[index, env.possible_agents.index(agent)] for agent in env.agents}
            env.step({agent: int(rng.choice(np.flatnonzero(row))) for agent, row in rows.items()})
            if not env.agents:
                env.reset()
    return np.stack(masks), np.stack(fallbacks)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_masks_on_recorded_scenes_are_unchanged(scenario):
    recorded = np.load(RECORDING)
    masks, fallbacks = rollout(scenario)
    expected = recorded[f"{scenario}_masks"]
    differs = np.flatnonzero((masks != expected).reshape(STEPS, -1).any(axis=1))
    assert not differs.size, f"{scenario}: the masks differ from the recording first at step {differs[0]}"
    assert np.array_equal(fallbacks, recorded[f"{scenario}_fallbacks"])
    assert (~masks).any(), "the recording never removes an action: it would not test the shield"


def main() -> None:
    arrays = {}
    for scenario in SCENARIOS:
        arrays[f"{scenario}_masks"], arrays[f"{scenario}_fallbacks"] = rollout(scenario)
    np.savez_compressed(RECORDING, **arrays)
    print(f"recorded {RECORDING} ({RECORDING.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
