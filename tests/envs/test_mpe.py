"""Simple Coordination II and Simple Spread II: PettingZoo conformance, seeding, the baseline
reward against a hand computation, the stage rule on scripted trajectories, the STL signals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test, render_test

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy
from envs.scenarios import SCENARIOS, get_scenario
from stlmarl.metrics import EpisodeScore
from stlmarl.stl import load_spec
from stlmarl.stl.reward import window_robustness

D_SAFE = load_spec(get_scenario("simple_spread2").spec_path).constants["D_safe"]

MODULES = {"simple_coordination2": simple_coordination2, "simple_spread2": simple_spread2}


@pytest.fixture(params=sorted(MODULES))
def module(request):
    return MODULES[request.param]


@pytest.mark.parametrize("n", [2, 3, 4])
def test_parallel_api(module, n):
    parallel_api_test(module.parallel_env(N=n), num_cycles=60)


@pytest.mark.parametrize("n", [2, 4])
def test_parallel_api_with_the_shield(module, n):
    env = module.parallel_env(N=n, shield=True)
    parallel_api_test(env, num_cycles=60)
    observations, _ = env.reset(seed=0)
    assert set(observations["agent_0"]) == {"observation", "action_mask"}
    assert env.metadata["name"].endswith("_v0_shielded")


@pytest.mark.parametrize("n", [2, 3, 4])
def test_parallel_seeding(module, n):
    parallel_seed_test(lambda: module.parallel_env(N=n), num_cycles=60)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_renders_headless(module, n):
    render_test(lambda render_mode=None: module.env(N=n, render_mode=render_mode))
    env = module.parallel_env(N=n, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (700, 700, 3)
    assert frame.std() > 0


def episode(env, seed: int, actions_seed: int = 0) -> list:
    rng = np.random.default_rng(actions_seed)
    _, infos = env.reset(seed=seed)
    trace = [infos]
    while env.agents:
        out = env.step({a: int(rng.integers(5)) for a in env.agents})
        trace.append(out)
    return trace


def test_equal_seeds_give_equal_episodes_and_different_seeds_differ(module):
    a, b, c = (module.parallel_env(N=3) for _ in range(3))
    first, second = episode(a, seed=7), episode(b, seed=7)
    assert repr(first) == repr(second)
    assert repr(episode(c, seed=8)) != repr(first)


def test_scenarios_are_registered():
    for name in ("simple_coordination2", "simple_spread2"):
        scenario = get_scenario(name)
        assert scenario.spec_path.name == f"{name}.yaml"
        assert scenario.env_steps == 750_000
        env = scenario.make_env(N=4)
        assert len(env.possible_agents) == 4
        assert hasattr(env, "snapshot")
    assert set(SCENARIOS) >= {"traffic_jam", "simple_coordination2", "simple_spread2"}


def test_infos_carry_every_signal_the_spec_reads(module):
    env = module.parallel_env(N=3)
    name = env.metadata["name"].removesuffix("_v0")
    spec = load_spec(get_scenario(name).spec_path)
    _, infos = env.reset(seed=0)
    for info in infos.values():
        assert set(info["stl_signals"]) >= set(spec.signal_names)
        assert set(info) >= {"collision", "crashed", "visited_first", "covered_second"}
    scenario = env.unwrapped.scenario  # the radii and the spacing come from the spec, not a copy
    assert (scenario.eps_first, scenario.eps_second, scenario.spacing) == tuple(
        spec.constants[k] for k in ("eps_1", "eps_2", "D_safe")
    )
    spec_signals = set(spec.signal_names) | {"dist_nearest_agent"}
    assert set(infos["agent_0"]["stl_signals"]) == spec_signals


def test_agents_and_landmarks_start_apart(module):
    env = module.parallel_env(N=4)
    for seed in range(30):
        env.reset(seed=seed)
        world = env.unwrapped.world
        for group in (world.agents, world.first_landmarks, world.second_landmarks):
            p = np.array([e.state.p_pos for e in group])
            gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 9
            assert gaps.min() >= D_SAFE


# ---------------------------------------------------------------- built scenes


def place(env, agents, first, second, velocity=None) -> None:
    """Put the agents and landmarks at the given positions (``[N, 2]``) and recompute the frame."""
    world = env.unwrapped.world
    for entity, p in zip(world.agents, agents, strict=True):
        entity.state.p_pos = np.array(p, dtype=float)
        entity.state.p_vel = np.zeros(2)
    for entity, p in zip(world.first_landmarks, first, strict=True):
        entity.state.p_pos = np.array(p, dtype=float)
    for entity, p in zip(world.second_landmarks, second, strict=True):
        entity.state.p_pos = np.array(p, dtype=float)
    if velocity is not None:
        for entity, v in zip(world.agents, velocity, strict=True):
            entity.state.p_vel = np.array(v, dtype=float)
    world.visited_first[:] = False
    world.visited_without[:] = False
    world.collided[:] = False
    env.unwrapped.scenario.refresh(world)


AGENTS = [[0.0, 0.0], [0.5, 0.0], [0.0, 0.2]]  # agents 0 and 2 touch (0.2 < 0.3)
FIRST = [[0.0, 0.05], [1.0, 0.0], [-0.5, -0.5]]  # agent 0 is within 0.1 of its first landmark
SECOND = [[0.6, 0.0], [0.0, 1.0], [0.5, 0.5]]


def test_coordination_baseline_reward_by_hand():
    env = simple_coordination2.parallel_env(N=3, c1=1.0, c2=0.1, local_ratio=0.5)
    env.reset(seed=0)
    place(env, AGENTS, FIRST, SECOND)
    scenario, world = env.unwrapped.scenario, env.unwrapped.world
    # agent 0 has visited its first landmark: goal = its second (distance 0.6), other = first (0.05)
    goal = [0.6, 0.5, np.hypot(0.5, 0.7)]
    other = [0.05, np.hypot(0.5, 1.0), np.hypot(0.5, 0.3)]
    expected_global = -1.0 * sum(goal) + 0.1 * sum(other)
    assert scenario.global_reward(world) == pytest.approx(expected_global, abs=1e-12)
    local = [scenario.reward(a, world) for a in world.agents]
    assert local == [-1.0, 0.0, -1.0]  # 0 and 2 touch each other
    # the env's reward: mpe2's mix, after a step in which nothing moves (all at rest, "stay")
    _, rewards, *_ = env.step(dict.fromkeys(env.agents, 0))
    contact = world.agents[0].state.p_pos - np.array(AGENTS[0])
    assert np.linalg.norm(contact) < 0.01  # contact forces nudge the touching pair, a little
    for i, agent in enumerate(env.possible_agents):
        assert rewards[agent] == pytest.approx(0.5 * expected_global + 0.5 * local[i], abs=0.02)


def test_spread_baseline_reward_by_hand():
    env = simple_spread2.parallel_env(N=3, c1=2.0, c2=0.5)
    env.reset(seed=0)
    place(env, AGENTS, FIRST, SECOND)
    scenario, world = env.unwrapped.scenario, env.unwrapped.world
    p = np.array(AGENTS)

    def cover(landmark):
        return np.linalg.norm(p - np.array(landmark), axis=1).min()

    # only stage-1 landmark 0 is covered (agent 0 at 0.05): its goal is stage-2 landmark 0
    goal = [cover(SECOND[0]), cover(FIRST[1]), cover(FIRST[2])]
    other = [cover(FIRST[0]), cover(SECOND[1]), cover(SECOND[2])]
    assert goal[0] == pytest.approx(0.1)  # agent 1 sits 0.1 from stage-2 landmark 0
    assert scenario.global_reward(world) == pytest.approx(-2.0 * sum(goal) + 0.5 * sum(other), abs=1e-12)


def scripted(env, waypoints_per_agent) -> list[dict]:
    """Teleport agent 0 through ``waypoints`` (the others stay where they are), one env step
    each with every agent at rest and staying; the infos after each step."""
    world = env.unwrapped.world
    out = []
    for p in waypoints_per_agent:
        world.agents[0].state.p_pos = np.array(p, dtype=float)
        world.agents[0].state.p_vel = np.zeros(2)
        _, _, _, _, infos = env.step(dict.fromkeys(env.agents, 0))
        out.append(infos["agent_0"])
    return out


@pytest.mark.parametrize("name", sorted(MODULES))
def test_second_stage_counts_only_after_the_first(name):
    env = MODULES[name].parallel_env(N=3)
    env.reset(seed=0)
    others = [[-0.9, 0.9], [0.9, -0.9]]
    first, second = [[0.5, 0.5], [-0.9, -0.2], [-0.2, -0.9]], [[-0.5, -0.5], [0.9, 0.2], [0.2, 0.9]]
    place(env, [[0.0, 0.0], *others], first, second)
    on_second, on_first = second[0], first[0]
    infos = scripted(env, [on_second, on_first, [0.0, 0.0], on_second])
    # on the second landmark first: covered only in distance, not in the task
    signals = infos[0]["stl_signals"]
    assert signals[f"{'dist' if name == 'simple_coordination2' else 'cover'}_second"] < 0.1
    assert (infos[0]["visited_first"], infos[0]["covered_second"]) == (False, False)
    assert (infos[1]["visited_first"], infos[1]["covered_second"]) == (True, False)
    assert (infos[2]["visited_first"], infos[2]["covered_second"]) == (True, False)  # memory
    assert (infos[3]["visited_first"], infos[3]["covered_second"]) == (True, True)
    assert [i["stl_signals"]["visited_first"] for i in infos] == [0.0, 1.0, 1.0, 1.0]
    # the STL reward sees the order: first_before_second is violated by the first step only (agent
    # 0's row scored alone: without Simple Spread II's difference credit, which needs every row)
    spec = dataclasses.replace(load_spec(get_scenario(name).spec_path), credit="own")
    score = EpisodeScore(spec, ["agent_0"])
    score.start({"agent_0": infos[0]})
    for info in infos[1:]:
        score.step({"agent_0": info})
    assert score.summary()["step_satisfaction/first_before_second"] == 0.0  # the window holds step 0
    clean = EpisodeScore(spec, ["agent_0"])
    clean.start({"agent_0": infos[1]})
    for info in infos[2:]:
        clean.step({"agent_0": info})
    assert clean.summary()["step_satisfaction/first_before_second"] == 1.0


def observation_parts(name: str, obs: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """One agent's observation split by its doc table (the module docstring)."""
    width = {"simple_coordination2": (2, 2, 2, 2, 1, 2), "simple_spread2": (2, 2, 2 * n, 2 * n, n, 2 * n)}[name]
    names = ("self_vel", "self_pos", "first_rel", "second_rel", "visited_first", "goal_rel")
    ends = np.cumsum(width)
    parts = {k: obs[end - w : end] for k, w, end in zip(names, width, ends, strict=True)}
    parts["others_rel"] = obs[ends[-1] :]
    return parts


@pytest.mark.parametrize("name", sorted(MODULES))
def test_observation_layout_and_the_goal_switching_at_the_visit(name):
    env = MODULES[name].parallel_env(N=3)
    env.reset(seed=0)
    agents = [[0.0, 0.0], [-0.9, 0.9], [0.9, -0.9]]
    first, second = [[0.5, 0.5], [-0.9, -0.2], [-0.2, -0.9]], [[-0.5, -0.5], [0.9, 0.2], [0.2, 0.9]]
    place(env, agents, first, second)
    world = env.unwrapped.world
    assert env.observation_space("agent_0").shape == world.frame.observations[0].shape
    before = observation_parts(name, world.frame.observations[0], 3)
    assert before["others_rel"] == pytest.approx(np.array(agents[1:]).ravel())
    if name == "simple_coordination2":
        assert before["first_rel"] == pytest.approx([0.5, 0.5])
        assert before["second_rel"] == pytest.approx([-0.5, -0.5])
        assert before["goal_rel"] == pytest.approx(before["first_rel"])  # not visited: the first
    else:  # every landmark, from agent 0 at the origin
        assert before["first_rel"] == pytest.approx(np.ravel(first))
        assert before["goal_rel"] == pytest.approx(np.ravel(first))
    infos = scripted(env, [first[0], [0.0, 0.0]])  # visit stage-1 landmark 0, then back to the origin
    assert infos[-1]["visited_first"]
    after = observation_parts(name, world.frame.observations[0], 3)
    if name == "simple_coordination2":
        assert after["visited_first"] == pytest.approx([1.0])
        assert after["goal_rel"] == pytest.approx([-0.5, -0.5])  # the second, once visited
        assert after["first_rel"] == pytest.approx([0.5, 0.5])
    else:  # only pair 0 switched; the other pairs still point at their stage-1 landmarks
        assert after["visited_first"] == pytest.approx([1.0, 0.0, 0.0])
        assert after["goal_rel"] == pytest.approx(np.ravel([second[0], first[1], first[2]]))


def test_spread_ranks_the_pairs_and_the_others_by_distance_and_gives_each_agent_its_nearest():
    env = simple_spread2.parallel_env(N=3)
    env.reset(seed=0)
    agents = [[0.0, 0.0], [0.9, 0.9], [-0.9, 0.5]]
    first = np.array([[0.8, 0.0], [0.0, 0.3], [-0.5, -0.5]])  # from agent 0: 0.8, 0.3, 0.71
    second = np.array([[0.5, -0.8], [-0.8, -0.8], [0.3, 0.9]])
    place(env, agents, first, second)
    world = env.unwrapped.world
    view = observation_parts("simple_spread2", world.frame.observations[0], 3)
    assert view["first_rel"] == pytest.approx(first[[1, 2, 0]].ravel())  # nearest goal first
    assert view["second_rel"] == pytest.approx(second[[1, 2, 0]].ravel())  # its pair's, in the same order
    assert view["goal_rel"] == pytest.approx(first[[1, 2, 0]].ravel())
    assert view["others_rel"] == pytest.approx(np.ravel([agents[2], agents[1]]))  # 1.03 before 1.27
    signals = env.unwrapped.stl_signals()
    assert signals["nearest_first"] == pytest.approx([0.3, np.hypot(0.1, 0.9), np.hypot(0.9, 0.2)])
    assert signals["nearest_second"] == pytest.approx([3.0, 3.0, 3.0])  # no stage-2 landmark open yet
    world.visited_first[1] = True  # pair 1 visited: its goal is now stage-2 landmark 1, 1.13 away
    env.unwrapped.scenario.refresh(world)
    view = observation_parts("simple_spread2", world.frame.observations[0], 3)
    assert view["goal_rel"] == pytest.approx(np.ravel([first[2], first[0], second[1]]))
    assert view["visited_first"] == pytest.approx([0.0, 0.0, 1.0])
    signals = env.unwrapped.stl_signals()
    assert signals["nearest_second"] == pytest.approx(np.linalg.norm(second[1] - np.array(agents), axis=1))
    counterfactual = world.frame.counterfactual  # without agent i, its own row reads 3: nobody there
    for name in ("nearest_first", "nearest_second"):
        expected = np.where(np.eye(3, dtype=bool), 3.0, signals[name][None, :])
        assert counterfactual[name] == pytest.approx(expected)


def test_spread_landmark_may_be_covered_by_any_agent():
    env = simple_spread2.parallel_env(N=2)
    env.reset(seed=0)
    place(env, [[0.0, 0.0], [0.8, 0.8]], first=[[0.8, 0.85], [0.0, 0.05]], second=[[-0.8, 0], [0.0, -0.8]])
    _, _, _, _, infos = env.step(dict.fromkeys(env.agents, 0))
    # agent 1 visits landmark 0 and agent 0 visits landmark 1: both stage-1 landmarks count
    assert infos["agent_0"]["visited_first"]
    assert infos["agent_1"]["visited_first"]
    coordination = simple_coordination2.parallel_env(N=2)
    coordination.reset(seed=0)
    place(coordination, [[0.0, 0.0], [0.8, 0.8]], first=[[0.8, 0.85], [0.0, 0.05]], second=[[-0.8, 0], [0.0, -0.8]])
    _, _, _, _, infos = coordination.step(dict.fromkeys(coordination.agents, 0))
    assert not infos["agent_0"]["visited_first"]
    assert not infos["agent_1"]["visited_first"]


@pytest.mark.parametrize("n", [2, 3, 4])
def test_spread_counterfactual_signals_leave_each_agent_out(n):
    """Agent i's ``stl_counterfactual``: every landmark's nearest distance among the other
    agents, and whether one of them has visited it so far (the expert drives, so some have)."""
    env = simple_spread2.parallel_env(N=n, shield=True)
    policy = expert_policy(env)
    obs, infos = env.reset(seed=n)
    eps = env.unwrapped.scenario.eps_first
    visited = np.zeros((n, n), dtype=bool)
    while True:
        position, _, first, second = env.unwrapped.world.positions()
        for i in range(n):
            others = np.delete(position, i, axis=0)
            to_first = np.linalg.norm(others[:, None] - first[None], axis=-1).min(axis=0)
            visited[i] |= to_first <= eps
            counterfactual = infos[f"agent_{i}"]["stl_counterfactual"]
            assert counterfactual["cover_first"] == pytest.approx(to_first, rel=1e-12)
            to_second = np.linalg.norm(others[:, None] - second[None], axis=-1).min(axis=0)
            assert counterfactual["cover_second"] == pytest.approx(to_second, rel=1e-12)
            assert counterfactual["visited_first"] == visited[i].astype(float).tolist()
        if not env.agents:
            break
        obs, *_, infos = env.step(policy(obs))
    assert visited.any()  # the others visit some landmarks without agent i
    assert not visited.all()  # and not all


def test_collision_and_crashed_follow_mpe2s_size_rule():
    env = simple_coordination2.parallel_env(N=3)
    env.reset(seed=0)
    place(env, [[0.0, 0.0], [0.29, 0.0], [-0.9, 0.9]], FIRST, SECOND)
    _, _, _, _, infos = env.step(dict.fromkeys(env.agents, 0))
    assert infos["agent_0"]["collision"]
    assert infos["agent_1"]["collision"]
    assert not infos["agent_2"]["collision"]
    world = env.unwrapped.world
    world.agents[1].state.p_pos = np.array([0.9, -0.9])
    world.agents[1].state.p_vel = np.zeros(2)
    _, _, _, _, infos = env.step(dict.fromkeys(env.agents, 0))
    assert not infos["agent_0"]["collision"]
    assert infos["agent_0"]["crashed"]
    assert infos["agent_0"]["stl_signals"]["dist_nearest_agent"] > 0.3


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="N"):
        simple_spread2.parallel_env(N=0)
    with pytest.raises(ValueError, match="local_ratio"):
        simple_coordination2.parallel_env(local_ratio=1.5)
    with pytest.raises(ValueError, match="max_cycles"):
        simple_coordination2.parallel_env(max_cycles=0)


def test_episodes_last_max_cycles(module):
    env = module.parallel_env(N=3, max_cycles=7)
    trace = episode(env, seed=0)
    assert len(trace) == 8
    assert not env.agents
    _, _, terminations, truncations, _ = trace[-1]
    assert all(truncations.values())
    assert not any(terminations.values())


def stage_robustness(name: str, d_second: list[float], visited: list[int]) -> dict[str, float]:
    """Each formula's robustness in ``name``'s shipped spec over a trace with the given distances to
    the second landmark and visit flags (the first landmark and the others 1 away)."""
    spec = load_spec(get_scenario(name).spec_path)
    first, second = MODULES[name].Scenario.SIGNALS
    steps = len(d_second)
    signals = {
        first: np.ones(steps),
        second: np.array(d_second),
        "visited_first": np.array(visited, dtype=float),
        "brake_gap": np.ones(steps),
    }
    if name == "simple_spread2":  # the agent rows: its own nearest landmarks, as far as the rest
        signals |= {"nearest_first": np.ones(steps), "nearest_second": np.ones(steps)}
    return {formula: float(rho) for formula, rho in window_robustness(spec, signals).items()}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_stage_order_term_pays_nothing_for_distance_to_the_second_landmark_once_visited(name):
    """The reward's first_before_second: after the visit its clipped robustness is one constant,
    whatever the distance to the second landmark (it must not cancel cover_second's pull);
    before the visit it is negative within eps_2 of the second landmark and grows with distance."""
    spec = load_spec(get_scenario(name).spec_path)
    (term,) = [f for f in spec.formulas if f.name == "first_before_second"]

    def clipped(d_second, visited):
        return float(term.clipped(np.array(stage_robustness(name, d_second, visited)["first_before_second"])))

    after = [clipped([1.2, 0.2, d], [0, 1, 1]) for d in (1.1, 0.8, 0.5, 0.05)]
    assert len(set(after)) == 1
    assert after[0] > 0
    before = [clipped([d], [0]) for d in (0.05, 0.3, 0.8)]
    assert before[0] < 0 < before[1] < before[2]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_cover_term_pulls_towards_the_second_landmark_only_after_the_visit(name):
    """The reward's cover_second is the task's "covered" (having visited the first): before the
    visit its robustness is -M/2 wherever the second landmark is (within M/2 + eps_2), so it
    does not pull agents off their stage-1 goal; after it, eps_2 - the last distance."""
    constants = load_spec(get_scenario(name).spec_path).constants
    eps, m = constants["eps_2"], constants["M"]

    def rho(d_second, visited):
        return stage_robustness(name, d_second, visited)["cover_second"]

    before = [rho([1.2, d], [0, 0]) for d in (1.2, 0.8, 0.3, 0.05)]
    np.testing.assert_allclose(before, -m / 2)
    after = [rho([1.2, 0.9, d], [0, 1, 1]) for d in (0.8, 0.3, 0.05)]
    np.testing.assert_allclose(after, [eps - 0.8, eps - 0.3, eps - 0.05])


@pytest.mark.parametrize("name", sorted(MODULES))
def test_settle_term_pays_satisfaction_of_covering_not_distance(name):
    """The reward's settle_second: the cover requirement with its predicate scaled by K and
    clipped at 1. After the visit its clipped robustness has the sign of "covered" (d <= eps_2)
    and saturates within 1/K of the disc's edge, so ending just inside rather than just outside
    the disc is worth 2 x its weight while distances further out pay nothing more; before the
    visit it is -1 wherever the second landmark is."""
    spec = load_spec(get_scenario(name).spec_path)
    (term,) = [f for f in spec.formulas if f.name == "settle_second"]
    assert term.paid == "progress"
    eps, k = spec.constants["eps_2"], spec.constants["K"]

    def clipped(d_second, visited):
        return float(term.clipped(np.array(stage_robustness(name, d_second, visited)["settle_second"])))

    inside = [clipped([1.2, 0.9, d], [0, 1, 1]) for d in (0.0, eps - 1 / k, eps - 0.5 / k)]
    outside = [clipped([1.2, 0.9, d], [0, 1, 1]) for d in (eps + 0.5 / k, eps + 1 / k, 0.4, 1.2)]
    np.testing.assert_allclose(inside, [1.0, 1.0, 0.5])
    np.testing.assert_allclose(outside, [-0.5, -1.0, -1.0, -1.0])
    before = [clipped([1.2, d], [0, 0]) for d in (1.2, 0.3, eps - 1 / k, 0.0)]
    np.testing.assert_allclose(before, -1.0)
