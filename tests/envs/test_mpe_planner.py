"""The exact one-agent planner of Simple Coordination II: its dynamics are mpe2's, its plans do
what they promise in the real env, and its two polygons bracket the disc."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import OptimizeResult

from envs.mpe import planner, simple_coordination2
from envs.mpe.expert import expert_policy
from envs.mpe.planner import Dynamics, control_map, plan_two_stages, team_bound

EPS = 0.1
RADII = {"eps_first": EPS, "eps_second": EPS}
#: mpe2's Discrete(5) unit pushes, written out here so the tests do not read them from the code under test
DIRECTIONS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=float)


def lone_agent(position, velocity, first, second):
    """A one-agent Simple Coordination II env placed in the given scene (``[2]`` each)."""
    env = simple_coordination2.parallel_env(N=1)
    env.reset(seed=0)
    world = env.unwrapped.world
    world.agents[0].state.p_pos = np.array(position, dtype=float)
    world.agents[0].state.p_vel = np.array(velocity, dtype=float)
    world.first_landmarks[0].state.p_pos = np.array(first, dtype=float)
    world.second_landmarks[0].state.p_pos = np.array(second, dtype=float)
    world.visited_first = np.zeros(1, dtype=bool)
    env.unwrapped.scenario.refresh(world)
    return env


def run(env, actions) -> list[dict]:
    infos = []
    for action in actions:
        _, _, _, _, step_infos = env.step({"agent_0": int(action)})
        infos.append(step_infos["agent_0"])
    return infos


def test_the_control_map_is_mpe2s_step_from_a_moving_start():
    env = simple_coordination2.parallel_env(N=1, max_cycles=60)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    run(env, rng.integers(0, 5, 7))  # moving now
    world = env.unwrapped.world
    p0, v0 = world.agents[0].state.p_pos.copy(), world.agents[0].state.p_vel.copy()
    assert np.abs(v0).max() > 0.05
    actions = rng.integers(0, 5, 25)
    a, c = control_map(Dynamics.of(env.unwrapped.scenario_model()), 25)
    for t, action in enumerate(actions, start=1):
        run(env, [action])
        predicted = p0 + a[t] * v0 + c[t, :t] @ DIRECTIONS[actions[:t]]
        np.testing.assert_allclose(world.agents[0].state.p_pos, predicted, atol=1e-9)


SCENES = [  # (position, velocity, first, second): each feasible in 25 steps, some only just
    ((-0.8, -0.8), (0.0, 0.0), (0.0, -0.6), (0.7, 0.5)),
    ((0.9, 0.9), (-0.6, 0.4), (0.2, 0.9), (-0.9, -0.2)),
    ((0.0, 0.0), (0.0, 0.0), (0.9, 0.0), (-0.9, 0.0)),
]


@pytest.mark.parametrize("scene", SCENES)
def test_a_plan_visits_then_ends_on_the_second_landmark_in_the_real_env(scene):
    env = lone_agent(*scene)
    dynamics = Dynamics.of(env.unwrapped.scenario_model())
    plan = plan_two_stages(dynamics, 25, *(np.array(x) for x in scene), **RADII)
    assert plan is not None
    assert plan.shape == (25,)
    infos = run(env, plan)
    assert any(i["visited_first"] for i in infos)
    assert infos[-1]["covered_second"]
    assert not env.agents  # the plan spans the episode


@pytest.mark.parametrize(
    ("scene", "steps_needed"),
    [
        # across the arena and back, 3.8 units with a turn: 25 steps one way cover at most 4.2
        (((-0.95, 0), (0, 0), (0.95, 0), (-0.95, 0)), 40),
        # two sides of a square, 3.6 units: the L1-ball relaxation of bench.mpe_reachability
        # reaches it in 25 steps, Discrete(5) (one axis per step) needs 26
        (((-0.9, 0.9), (0, 0), (0.9, 0.9), (0.9, -0.9)), 26),
    ],
)
def test_a_scene_out_of_reach_in_25_steps_has_no_plan_until_there_is_time(scene, steps_needed):
    scene = [np.array(x, dtype=float) for x in scene]
    dynamics = Dynamics()
    assert plan_two_stages(dynamics, 25, *scene, **RADII, inner=False) is None  # proven: no plan
    assert plan_two_stages(dynamics, 25, *scene, **RADII) is None
    plan = plan_two_stages(dynamics, steps_needed, *scene, **RADII)
    placed = lone_agent(*scene)
    placed.unwrapped.max_cycles = steps_needed
    infos = run(placed, plan)
    assert any(i["visited_first"] for i in infos)
    assert infos[-1]["covered_second"]


def test_already_visited_needs_only_the_end():
    scene = [np.array(x, dtype=float) for x in ((0.0, 0.0), (0, 0), (0.95, 0.95), (0.3, 0.0))]
    dynamics = Dynamics()
    assert plan_two_stages(dynamics, 6, *scene, **RADII) is None  # the first landmark is too far
    plan = plan_two_stages(dynamics, 6, *scene, **RADII, visited=True)
    _, c = control_map(dynamics, 6)
    assert np.linalg.norm(c[6] @ DIRECTIONS[plan] - scene[3]) <= EPS


def test_the_inner_polygon_never_finds_what_the_outer_one_rules_out():
    rng = np.random.default_rng(7)
    dynamics = Dynamics()
    answers = []
    for _ in range(12):
        position, first, second = rng.uniform(-1, 1, (3, 2))
        inner = plan_two_stages(dynamics, 14, position, np.zeros(2), first, second, **RADII) is not None
        outer = plan_two_stages(dynamics, 14, position, np.zeros(2), first, second, **RADII, inner=False) is not None
        assert outer or not inner
        answers.append((inner, outer))
    assert {True, False} <= {inner for inner, _ in answers}  # the instances are not all one way


def test_a_solve_that_fails_is_an_error_not_a_proof_that_no_plan_exists(monkeypatch):
    failed = OptimizeResult(status=4, message="numerical trouble", x=None)
    monkeypatch.setattr(planner, "milp", lambda *args, **kwargs: failed)
    with pytest.raises(RuntimeError, match="status 4"):
        plan_two_stages(Dynamics(), 5, np.zeros(2), np.zeros(2), np.ones(2), np.ones(2), **RADII)


def test_a_plan_needs_a_step():
    with pytest.raises(ValueError, match="at least one step"):
        plan_two_stages(Dynamics(), 0, np.zeros(2), np.zeros(2), np.ones(2), np.ones(2), **RADII)


@pytest.mark.parametrize(
    ("distance", "angle"),
    [
        (0.1005, np.pi / 16),  # outside the disc, inside the circumscribed 16-gon's corner
        (0.0995, 0.0),  # inside the disc, outside the inscribed 16-gon's side
        (0.09, 0.3),  # inside both
    ],
)
def test_the_polygons_bracket_the_disc_at_its_edge(distance, angle):
    # one step from rest: the agent cannot move, so it ends where it starts, `distance` from the landmark
    start = np.zeros(2)
    landmark = distance * np.array([np.cos(angle), np.sin(angle)])
    plan = {
        inner: plan_two_stages(
            Dynamics(), 1, start, np.zeros(2), landmark, landmark, **RADII, visited=True, inner=inner
        )
        for inner in (True, False)
    }
    assert plan[False] is not None  # the circumscribed polygon rules out nothing inside it
    assert (plan[True] is not None) == (
        distance < EPS * np.cos(np.pi / 16)
    )  # the inscribed one: only what is surely in


def team_scene(*agents):
    """``(position, velocity, first, second)`` ``[N, 2]`` each from one ``(position, first,
    second)`` per agent, all at rest."""
    position, first, second = (np.array(column, dtype=float) for column in zip(*agents, strict=True))
    return position, np.zeros_like(position), first, second


TEAM = {**RADII, "d_safe": 0.3, "sides": 8}


def test_the_team_bound_counts_the_agents_that_can_do_both_stages_alone_when_far_apart():
    easy = [((-0.8, -0.8), (-0.8, -0.5), (-0.5, -0.5)), ((0.8, 0.8), (0.8, 0.5), (0.5, 0.5))]
    across_and_back = ((-0.95, 0.0), (0.95, 0.0), (-0.95, 0.0))  # 40 steps needed (above)
    assert team_bound(Dynamics(), 25, *team_scene(*easy), **TEAM) == 2
    assert team_bound(Dynamics(), 25, *team_scene(*easy, across_and_back), **TEAM) == 2
    assert team_bound(Dynamics(), 25, *team_scene(across_and_back), **TEAM) == 0


def test_two_agents_cannot_both_end_on_one_spot_d_safe_apart():
    spot = (0.0, 0.0)  # within 0.1 of it, two agents are at most 0.2 apart
    scene = team_scene(((-0.5, 0.0), (-0.3, 0.0), spot), ((0.5, 0.0), (0.3, 0.0), spot))
    assert team_bound(Dynamics(), 25, *scene, **TEAM) == 1
    assert team_bound(Dynamics(), 25, *scene, **{**TEAM, "d_safe": 0.1}) == 2  # room enough at 0.1


def test_a_visited_agent_needs_only_its_second_landmark():
    scene = team_scene(((0.0, 0.0), (0.95, 0.95), (0.3, 0.0)))
    assert team_bound(Dynamics(), 6, *scene, **TEAM) == 0  # the first landmark is too far
    assert team_bound(Dynamics(), 6, *scene, **TEAM, visited=np.array([True])) == 1


def test_the_team_bound_is_never_below_what_the_shielded_expert_does_nor_above_the_lone_plans():
    env = simple_coordination2.parallel_env(N=3, shield=True)
    raw = env.unwrapped
    dynamics = Dynamics.of(raw.scenario_model())
    policy = expert_policy(env)
    for seed in range(3):
        observations, infos = env.reset(seed=seed)
        position, velocity, first, second = raw.world.positions()
        bound = team_bound(dynamics, raw.max_cycles, position, velocity, first, second, **TEAM)
        alone = sum(
            plan_two_stages(dynamics, 25, position[i], velocity[i], first[i], second[i], **RADII, inner=False)
            is not None
            for i in range(3)
        )
        while env.agents:
            observations, _, _, _, infos = env.step(policy(observations))
        covered = sum(bool(infos[a]["covered_second"]) for a in env.possible_agents)
        assert covered <= bound <= alone, (seed, covered, bound, alone)


def test_a_team_that_cannot_be_kept_apart_is_named():
    too_close = team_scene(((0.0, 0.0), (0.5, 0.5), (0.5, 0.5)), ((0.1, 0.0), (-0.5, 0.5), (-0.5, 0.5)))
    with pytest.raises(ValueError, match=r"0\.3 apart"):  # at rest 0.1 apart: the first step cannot part them
        team_bound(Dynamics(), 5, *too_close, **TEAM)


def test_a_team_solve_that_fails_is_an_error_not_a_bound(monkeypatch):
    failed = OptimizeResult(status=1, message="time limit reached", x=None, fun=None)
    monkeypatch.setattr(planner, "milp", lambda *args, **kwargs: failed)
    with pytest.raises(RuntimeError, match="status 1"):
        team_bound(Dynamics(), 5, *team_scene(((0, 0), (1, 1), (1, 1))), **TEAM)
