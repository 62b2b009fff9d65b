"""How many agents *can* do Simple Coordination II's two stages in time: an upper bound, beside the expert.

How to run:  .venv/bin/python -m bench.mpe_reachability [--episodes 50] [--N 3]

For every agent of the held-out evaluation episodes (seeds ``2**31 + k``, the ones the learning
target is measured on) it decides whether *any* sequence of controls could visit the agent's
stage-1 landmark (within ``eps_1``) and end the episode on its stage-2 landmark (within ``eps_2``)
after ``max_cycles`` steps, alone in the arena. It relaxes the task three ways, so the share it
prints is an upper bound on what any policy reaches, shielded or not:

- controls: mpe2's Discrete(5) pushes one axis at a time (``u`` in {0, +-e_x, +-e_y}); the bound
  lets ``u`` range over their convex hull, the L1 ball ``|u_x| + |u_y| <= 1``;
- the radii: a disc of radius ``eps`` is replaced by the octagon around it;
- the other agents: ignored (no avoidance, no detours; their contact forces cannot push an agent
  under the shield, which keeps them apart, and are left out).

Then the same question without the first relaxation, exactly for Discrete(5)
(:func:`envs.mpe.planner.plan_two_stages`, a mixed-integer program): the share of agents with a
plan inside the inscribed 16-gon (they can do it) and the share not ruled out by the
circumscribed one (no more can). Then for the team at once (:func:`envs.mpe.planner.team_bound`):
the most agents of each episode that joint controls bring through both stages while every pair
stays ``D_safe`` apart after every step, which the shield's barrier implies, whichever its backup
(so this bounds every shielded policy). The expert (``envs.mpe.expert``) runs the same episodes,
with and without the shield (the spec's backup, braking), for comparison; ``bench.shield_safety``
compares the backups.

Dynamics (mpe2's, exact): ``p' = p + v dt``, ``v' = (1 - d) v + sensitivity u dt / m`` from rest,
so every position is linear in the controls and each question is one linear feasibility problem
(per agent and visiting step; scipy's HiGHS).

"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import linprog

from envs.mpe import simple_coordination2
from envs.mpe.expert import expert_policy
from envs.mpe.model import ACTION_DIRECTIONS
from envs.mpe.planner import Dynamics, control_map, plan_two_stages, team_bound
from stlmarl.rllib.evaluation import EVAL_SEED_BASE

OCTAGON = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
OCTAGON_SCALE = np.linalg.norm(OCTAGON, axis=1)  # n . (p - c) <= eps |n| holds on the disc
L1_BALL = OCTAGON[4:]  # +-u_x +-u_y <= 1


def can_do_both_stages(c: np.ndarray, start, first, second, *, eps_first: float, eps_second: float) -> bool:
    """Whether controls in the L1 ball reach ``first`` (octagon of ``eps_first``) at some step and
    end on ``second`` (octagon of ``eps_second``) at the last step, from ``start`` at rest."""
    steps = c.shape[1]
    rows, bounds = [], []
    for j in range(steps):  # the controls' L1 ball
        for n in L1_BALL:
            row = np.zeros(2 * steps)
            row[j], row[steps + j] = n
            rows.append(row)
            bounds.append(1.0)

    def within(t: int, centre, eps: float):
        return (
            [np.concatenate([n[0] * c[t], n[1] * c[t]]) for n in OCTAGON],
            [eps * s - n @ (start - centre) for n, s in zip(OCTAGON, OCTAGON_SCALE, strict=True)],
        )

    end_rows, end_bounds = within(steps, second, eps_second)
    for visit in range(1, steps + 1):
        visit_rows, visit_bounds = within(visit, first, eps_first)
        result = linprog(
            np.zeros(2 * steps),
            A_ub=np.array(rows + visit_rows + end_rows),
            b_ub=np.array(bounds + visit_bounds + end_bounds),
            bounds=(None, None),
            method="highs",
        )
        if result.status == 0:
            return True
    return False


def expert_covered(n_agents: int, episodes: int, shield: bool) -> float:
    """The expert's share of agents covering their stage-2 landmark at the end, on the same seeds."""
    env = simple_coordination2.parallel_env(N=n_agents, shield=shield)
    policy = expert_policy(env)
    covered = []
    for k in range(episodes):
        observations, infos = env.reset(seed=EVAL_SEED_BASE + k)
        while env.agents:
            observations, _, _, _, infos = env.step(policy(observations))
        covered += [bool(infos[a]["covered_second"]) for a in env.possible_agents]
    return float(np.mean(covered))


def model_error(c: np.ndarray, n_agents: int, seed: int = 0) -> float:
    """Largest gap between mpe2's positions after random discrete actions and ``c``'s prediction
    (``c``: :func:`envs.mpe.planner.control_map`'s, from rest)."""
    env = simple_coordination2.parallel_env(N=n_agents)
    env.reset(seed=seed)
    start = env.unwrapped.world.positions()[0]
    actions = np.random.default_rng(seed).integers(0, 5, size=(c.shape[1], n_agents))
    for step in actions:
        env.step({agent: int(a) for agent, a in zip(env.possible_agents, step, strict=True)})
    predicted = start + np.einsum("j,jik->ik", c[-1], ACTION_DIRECTIONS[actions])
    return float(np.abs(env.unwrapped.world.positions()[0] - predicted).max())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--N", type=int, default=3)
    args = parser.parse_args(argv)
    env = simple_coordination2.parallel_env(N=args.N)
    raw = env.unwrapped
    world, scenario = raw.world, raw.scenario
    dynamics = Dynamics.of(raw.scenario_model())
    _, c = control_map(dynamics, raw.max_cycles)
    eps = {"eps_first": scenario.eps_first, "eps_second": scenario.eps_second}
    d_safe = scenario.spacing  # the spec's D_safe (envs.mpe.raw.TwoStageEnv)
    relaxed, outer, inner, team = [], [], [], []
    for k in range(args.episodes):
        env.reset(seed=EVAL_SEED_BASE + k)
        position, velocity, first, second = world.positions()
        team.append(team_bound(dynamics, raw.max_cycles, position, velocity, first, second, **eps, d_safe=d_safe))
        for i in range(args.N):
            relaxed.append(can_do_both_stages(c, position[i], first[i], second[i], **eps))
            scene = (dynamics, raw.max_cycles, position[i], velocity[i], first[i], second[i])
            outer.append(plan_two_stages(*scene, **eps, inner=False) is not None)
            inner.append(outer[-1] and plan_two_stages(*scene, **eps, inner=True) is not None)
    agents = len(relaxed)
    print(
        f"Simple Coordination II, N={args.N}, {args.episodes} held-out episodes ({agents} agents), "
        f"{raw.max_cycles} steps:"
    )
    print(f"  the bound's dynamics against mpe2's step: {model_error(c, args.N):.1e} (max position error)")
    print(f"  upper bound (relaxed, alone):      {np.mean(relaxed):6.1%} can visit, then cover at the end")
    print(
        f"  Discrete(5), alone, exact (MILP):  {np.mean(inner):6.1%} to {np.mean(outer):.1%} "
        "(a plan found / not ruled out)"
    )
    print(f"  Discrete(5), team, D_safe apart:   {sum(team) / agents:6.1%} at most (MILP, every pair, every step)")
    for shield in (False, True):
        share = expert_covered(args.N, args.episodes, shield)
        print(f"  scripted expert, shield {'on ' if shield else 'off'}:      {share:6.1%} cover at the end")


if __name__ == "__main__":
    main()
