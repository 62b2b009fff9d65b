"""EpisodeScore: the STL reward per step, episode metrics, cheap copies."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest
import yaml

from envs import traffic_jam
from envs.scenarios import get_scenario
from envs.specs import spec_path
from stlmarl.metrics import EpisodeScore
from stlmarl.stl import STLError, load_spec
from stlmarl.stl.reward import window_reward, window_robustness

SPEC = load_spec(spec_path("traffic_jam"))


def random_episode(seed: int):
    env = traffic_jam.parallel_env(n_agents=3)
    rng = np.random.default_rng(seed)
    _, reset_infos = env.reset(seed=seed)
    steps = []
    while env.agents:
        steps.append(env.step({a: int(rng.integers(8)) for a in env.agents})[4])
    return env.possible_agents, reset_infos, steps


def test_rewards_are_the_specs_reward_over_the_partial_trajectory():
    agents, reset_infos, steps = random_episode(seed=2)
    score = EpisodeScore(SPEC, agents)
    score.start(reset_infos)
    history = {a: [reset_infos[a]["stl_signals"]] for a in agents}
    for infos in steps:
        rewards = score.step(infos)
        assert set(rewards) == set(infos)
        for agent, info in infos.items():
            history[agent].append(info["stl_signals"])
            window = history[agent][-SPEC.window :]
            signals = {n: np.array([s[n] for s in window]) for n in SPEC.signal_names}
            assert rewards[agent] == pytest.approx(float(window_reward(SPEC, signals)), rel=1e-9)


def test_team_share_trains_on_the_mix_and_reports_each_agents_own_return():
    agents, reset_infos, steps = random_episode(seed=2)
    shared = load_spec({**yaml.safe_load(spec_path("traffic_jam").read_text()), "team_share": 0.25})
    own, mixed = EpisodeScore(SPEC, agents), EpisodeScore(shared, agents)
    own.start(reset_infos)
    mixed.start(reset_infos)
    for infos in steps:
        plain, rewards = own.step(infos), mixed.step(infos)
        mean = np.mean(list(plain.values()))
        for agent in infos:
            assert rewards[agent] == pytest.approx(0.75 * plain[agent] + 0.25 * mean, rel=1e-12)
    assert mixed.stl_return == pytest.approx(own.stl_return)  # the report is each agent's own


def test_summary_counts_crashes_arrivals_and_returns():
    agents, reset_infos, steps = random_episode(seed=0)
    score = EpisodeScore(SPEC, agents)
    score.start(reset_infos)
    total = dict.fromkeys(agents, 0.0)
    for infos in steps:
        for agent, r in score.step(infos).items():
            total[agent] += r
    crashed = {a for infos in steps for a, i in infos.items() if i["crashed"]}
    summary = score.summary()
    assert summary["collisions"] == len(crashed)
    assert summary["safety_rate"] == float(not crashed)
    assert summary["stl_return"] == pytest.approx(sum(total.values()))
    for agent in agents:
        assert summary[f"stl_return/{agent}"] == pytest.approx(total[agent])
    for f in SPEC.formulas:
        assert 0.0 <= summary[f"step_satisfaction/{f.name}"] <= 1.0


def test_copies_share_the_spec_and_pickles_leave_it_behind():
    agents, reset_infos, steps = random_episode(seed=1)
    score = EpisodeScore(SPEC, agents)
    score.start(reset_infos)
    twin = copy.deepcopy(score)
    assert twin.spec is SPEC
    assert twin.window.spec is SPEC
    score.step(steps[0])
    assert twin.steps.sum() == 0  # the copy's arrays are its own
    shipped = pickle.loads(pickle.dumps(score))
    assert shipped.spec is None
    assert shipped.summary()["stl_return"] == pytest.approx(score.summary()["stl_return"])


def test_bad_infos_are_named():
    score = EpisodeScore(SPEC, ["a", "b"])
    with pytest.raises(STLError, match=r"lack agent\(s\) \['b'\]"):
        score.start({"a": {"stl_signals": {}}})
    with pytest.raises(STLError, match="no 'stl_signals'"):
        score.start({"a": {}, "b": {}})
    with pytest.raises(STLError, match="lack 'dist_blocked'"):
        score.start({a: {"stl_signals": {"speed": 1.0}} for a in ("a", "b")})
    with pytest.raises(STLError, match="unknown agent 'c'"):
        score.step({"c": {"stl_signals": {}}})


def test_arrival_rate_fallback_share_and_the_robustness_history():
    from envs.traffic_jam.expert import expert_policy

    env = traffic_jam.parallel_env(n_agents=3, shield=True)
    policy = expert_policy(env)
    obs, infos = env.reset(seed=0)
    score = EpisodeScore(SPEC, env.possible_agents, record_robustness=True)
    score.start(infos)
    present = []  # per step: which agents took part
    while env.agents:
        live = list(env.agents)
        obs, _, _, _, infos = env.step(policy(obs))
        score.record_shield(dict.fromkeys(live, 0), {a: a == live[0] for a in live})  # one fallback per step
        score.step(infos)
        present.append(np.array([a in infos for a in env.possible_agents]))
    summary = score.summary()
    arrived = int(env.env.core.arrived.sum())
    assert arrived >= 1
    assert summary["arrivals"] == arrived
    assert summary["arrival_rate"] == pytest.approx(arrived / 3)
    assert summary["shield/fallback_share"] == pytest.approx(len(present) / np.sum(present))
    history = score.robustness_history
    assert len(history) == len(present)
    for rho, here in zip(history, present, strict=True):
        assert set(rho) == {f.name for f in SPEC.formulas}
        for values in rho.values():
            np.testing.assert_array_equal(np.isnan(values), ~here)  # NaN exactly where absent
    arrival = max(t for t, here in enumerate(present) if here[0])  # agent 0's last step
    assert env.env.core.arrived[0]
    assert history[arrival]["reach_destination"][0] >= 0.0  # within eps_2 of the destination
    assert EpisodeScore(SPEC, env.possible_agents).robustness_history is None


def test_end_of_episode_flags_are_reported_as_shares_of_agents():
    spec = dataclasses.replace(load_spec(spec_path("simple_spread2")), credit="own")  # rows scored alone
    signals = {"cover_first": 1.0, "cover_second": 1.0, "visited_first": 0.0, "brake_gap": 1.0}
    signals |= {"nearest_first": 1.0, "nearest_second": 1.0}
    flags = get_scenario("simple_spread2").flags  # the scenario's own metrics, declared once
    assert flags == ("visited_first", "covered_second")
    score = EpisodeScore(spec, ["a", "b"], flags=flags)
    info = {"stl_signals": signals, "visited_first": False, "covered_second": False}
    score.start({"a": info, "b": info})
    score.step({"a": {**info, "visited_first": True, "covered_second": True}, "b": {**info, "visited_first": True}})
    score.step({"a": {**info, "visited_first": True}, "b": {**info, "visited_first": True}})  # a left its landmark
    summary = score.summary()
    assert summary["visited_first"] == 1.0
    assert summary["covered_second"] == 0.0  # at the end, not at some step
    plain = EpisodeScore(spec, ["a"], flags=flags)
    plain.start({"a": {"stl_signals": signals}})
    assert "covered_second" not in plain.summary()  # only where the infos carry it
    unasked = EpisodeScore(spec, ["a"])
    unasked.start({"a": info})
    assert "visited_first" not in unasked.summary()  # only the flags it is given


def test_a_formula_paid_at_end_or_as_progress_adds_its_value_at_each_agents_last_step():
    """Traffic-jam agents leave at different steps (arrived or crashed; the rest at the time
    limit). A formula paid at_end adds its weighted, clipped robustness over the window ending at
    the agent's own last step, once; paid as progress, the same value accrues step by step (the
    change since the agent's previous step): both on top of the formulas paid every step, both
    with the same return."""
    data = yaml.safe_load(spec_path("traffic_jam").read_text())
    goal = next(f for f in data["formulas"] if f["name"] == "stop_before_narrow_road")
    every_step = load_spec({**data, "formulas": [f for f in data["formulas"] if f is not goal]})
    goal.update(paid="at_end", weight=3.0, clip=2.0)
    at_end = load_spec(data)
    goal.update(paid="progress")
    progress = load_spec(data)
    env = traffic_jam.parallel_env(n_agents=3)
    rng = np.random.default_rng(1)
    _, infos = env.reset(seed=1)
    specs = {"at_end": at_end, "progress": progress, "every_step": every_step}
    scores = {name: EpisodeScore(spec, env.possible_agents) for name, spec in specs.items()}
    for score in scores.values():
        score.start(infos)
    history = {a: [infos[a]["stl_signals"]] for a in env.possible_agents}

    def goal_value(agent: str) -> float:  # 3 * clip(rho), over the window ending at the agent's latest step
        window = history[agent][-at_end.window :]
        trace = {n: np.array([s[n] for s in window]) for n in at_end.signal_names}
        rho = window_robustness(at_end, trace)[goal["name"]]
        return 3.0 * min(max(float(rho), -2.0), 2.0)

    last_steps, satisfied, previous = {}, [], dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        _, _, terminations, truncations, infos = env.step({a: int(rng.integers(8)) for a in env.agents})
        ended = [a for a in infos if terminations[a] or truncations[a]]
        rewards = {name: score.step(infos, ended) for name, score in scores.items()}
        for agent in infos:
            history[agent].append(infos[agent]["stl_signals"])
            plain, value = rewards["every_step"][agent], goal_value(agent)
            assert rewards["progress"][agent] == pytest.approx(plain + value - previous[agent], rel=1e-9, abs=1e-12)
            previous[agent] = value
            if agent in ended:
                last_steps[agent] = len(history[agent])
                satisfied.append(value >= 0)
            assert rewards["at_end"][agent] == pytest.approx(plain + value * (agent in ended), rel=1e-9, abs=1e-12)
    assert len(set(last_steps.values())) > 1  # the agents did leave at different steps
    np.testing.assert_allclose(scores["progress"].stl_return, scores["at_end"].stl_return, rtol=1e-9)
    assert 0 < np.mean(satisfied) < 1, satisfied  # so that shares of ends and of steps differ
    assert scores["at_end"].ended.all()
    for name in ("at_end", "progress"):  # satisfaction: of the ends for at_end, of the steps otherwise
        share = scores[name].summary()["step_satisfaction/stop_before_narrow_road"]
        assert (share == pytest.approx(np.mean(satisfied))) == (name == "at_end")
    with pytest.raises(STLError, match="ends at a step it has no info for"):
        scores["at_end"].push({"agent_0": {"stl_signals": history["agent_0"][-1]}}, ["agent_1"])
