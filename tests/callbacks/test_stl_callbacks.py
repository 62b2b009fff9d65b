"""The STL reward callback on a real env runner: rewards written into the episode, metrics."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

from callbacks.stl import SCORE_KEY, STLCallbacks, stl_callbacks
from envs.scenarios import get_scenario
from stlmarl.metrics import EPISODE_METRICS, EpisodeScore
from stlmarl.stl import load_spec
from tests.rllib.tiny import SCENARIO, small_config


def offline_rewards(episode, spec) -> dict[str, list[float]]:
    """The STL rewards recomputed from the episode's own infos, step by step."""
    agents = sorted(episode.agent_episodes)
    score = EpisodeScore(spec, agents)
    score.start(episode.get_infos(0))
    steps = [episode.get_infos(t) for t in range(1, episode.env_t + 1)]
    last = {a: max(t for t, infos in enumerate(steps) if a in infos) for a in agents if any(a in i for i in steps)}
    rewards: dict[str, list[float]] = {a: [] for a in agents}
    for t, infos in enumerate(steps):
        ended = [a for a in infos if last[a] == t and episode.agent_episodes[a].is_done]
        for agent, r in score.step(infos, ended).items():
            rewards[agent].append(r)
    return rewards


def sample_one_episode(reward: str, spec=None):
    runner = MultiAgentEnvRunner(config=small_config(shield=True, reward=reward, envs_per_runner=1, spec=spec))
    (episode,) = runner.sample(num_episodes=1)
    logged = runner.get_metrics()[EPISODE_METRICS]  # every episode metric, in the callback's namespace
    metrics = {k: v.peek() if hasattr(v, "peek") else v for k, v in logged.items()}
    runner.stop()
    return episode, metrics


@pytest.mark.parametrize("reward", ["stl", "baseline"])
def test_rewards_and_stl_return(ray_session, reward):
    episode, metrics = sample_one_episode(reward)
    spec = load_spec(SCENARIO.spec_path)
    expected = offline_rewards(episode, spec)
    for agent, agent_episode in episode.agent_episodes.items():
        got = np.asarray(agent_episode.get_rewards())
        if reward == "stl":
            np.testing.assert_allclose(got, expected[agent], rtol=1e-9)
        else:  # the env's hand reward is trained on; it is not the STL reward
            assert not np.allclose(got, expected[agent])
    stl_return = sum(sum(v) for v in expected.values())
    assert metrics["stl_return"] == pytest.approx(stl_return)
    assert metrics["stl_return/agent_0"] == pytest.approx(sum(expected["agent_0"]))
    assert metrics["safety_rate"] == 1.0  # shield on
    for key in ("collisions", "arrivals", "mean_wait", "shield/interventions", "step_satisfaction/safe_distance"):
        assert key in metrics, key
    assert isinstance(episode.custom_data[SCORE_KEY], EpisodeScore)


def test_rewards_of_several_envs_scored_together_are_each_episodes_own(ray_session):
    """Rewards are scored in one batch per vector step: with 3 sub-envs whose episodes are at
    different steps, every step of every chunk (the last before a chunk is cut included) still
    carries its own episode's STL reward."""
    runner = MultiAgentEnvRunner(config=small_config(shield=True, reward="stl", envs_per_runner=3))
    spec = load_spec(SCENARIO.spec_path)
    checked = 0
    chunks = runner.sample(num_timesteps=150) + runner.sample(num_episodes=4)  # ends and cuts
    runner.stop()
    for episode in chunks:
        if episode.env_t_started != 0:
            continue  # a continuation: its window began in an earlier chunk
        expected = offline_rewards(episode, spec)
        for agent, agent_episode in episode.agent_episodes.items():
            got = np.asarray(agent_episode.get_rewards())
            np.testing.assert_allclose(got, expected[agent][: len(got)], rtol=1e-9)
            checked += len(got)
    assert checked > 300


def test_difference_rewards_scored_in_one_batch_are_each_episodes_own(ray_session, tmp_path):
    """With ``credit: difference`` (Simple Spread II) the callback scores the counterfactual
    windows of a vector step together too; every reward is still the one the episode's own
    infos give, step by step."""
    data = yaml.safe_load(get_scenario("simple_spread2").spec_path.read_text())
    data.pop("team_share", None)
    path = tmp_path / "difference.yaml"
    path.write_text(yaml.safe_dump({**data, "credit": "difference"}))
    spread = get_scenario("simple_spread2")
    runner = MultiAgentEnvRunner(config=small_config(scenario=spread, envs_per_runner=3, spec=path))
    chunks = runner.sample(num_timesteps=120) + runner.sample(num_episodes=3)
    runner.stop()
    spec, own = load_spec(path), load_spec({**data, "credit": "own"})
    checked = 0
    for episode in chunks:
        if episode.env_t_started != 0:
            continue
        expected, unshared = offline_rewards(episode, spec), offline_rewards(episode, own)
        for agent, agent_episode in episode.agent_episodes.items():
            got = np.asarray(agent_episode.get_rewards())
            np.testing.assert_allclose(got, expected[agent][: len(got)], rtol=1e-9)
            assert not np.allclose(got, unshared[agent][: len(got)])
            checked += len(got)
    assert checked > 200


def test_a_formula_paid_at_end_is_written_at_each_agents_last_step(ray_session, tmp_path):
    """With reaching the destination paid ``at_end`` (weight 50), the episode's rewards are the
    offline ones, whose last step per agent carries the end term (and only it differs from the
    step-only reward)."""
    data = yaml.safe_load(SCENARIO.spec_path.read_text())
    goal = next(f for f in data["formulas"] if f["name"] == "reach_destination")
    goal.update(paid="at_end", weight=50.0)
    path = tmp_path / "at_end.yaml"
    path.write_text(yaml.safe_dump(data))
    episode, metrics = sample_one_episode("stl", spec=path)
    spec = load_spec(path)
    expected = offline_rewards(episode, spec)
    every_step = offline_rewards(
        episode, load_spec({**data, "formulas": [f for f in data["formulas"] if f is not goal]})
    )
    for agent, agent_episode in episode.agent_episodes.items():
        got = np.asarray(agent_episode.get_rewards())
        np.testing.assert_allclose(got, expected[agent], rtol=1e-9)
        differs = ~np.isclose(got, every_step[agent], rtol=1e-9, atol=1e-12)
        assert differs[-1], agent  # the end term, at the last step
        assert not differs[:-1].any(), agent  # and only there
    assert metrics["stl_return"] == pytest.approx(sum(sum(v) for v in expected.values()))


def test_bad_reward_mode_is_refused():
    with pytest.raises(ValueError, match="reward mode"):
        stl_callbacks(SCENARIO.spec_path, reward="hand")
    with pytest.raises(ValueError, match="reward mode"):
        STLCallbacks(SCENARIO.spec_path, reward="")
