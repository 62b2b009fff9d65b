"""The scripted references of the MPE training tables, on the episodes a training is evaluated on.

How to run:  .venv/bin/python -m bench.mpe_references [--scenario simple_spread2] [--episodes 50] [--N 3]

A learning claim stands beside an upper reference and a floor, measured the same way. This runs
each reference through the training's own evaluation (:func:`stlmarl.rllib.evaluation.evaluate`:
the held-out seeds ``2**31 + k``, the scenario's shield, its spec's STL return) and prints the
table row a trained policy is compared with:

- ``expert``: :func:`envs.mpe.expert.expert_policy` (Simple Spread II: landmarks assigned at the
  first step, the assignment of least total distance);
- ``local`` (Simple Spread II): every agent heads for the nearest current goal that no other agent
  is nearer to (``expert_policy(env, local=True)``), a decentralized reactive rule;
- ``nearest`` (Simple Spread II): every agent heads for its nearest current goal, whoever else is
  nearer (``local=True, free=False``), the rule the version-5 learners end up matching;
- ``random``: a uniformly random allowed action (the floor; its draws seeded by ``--seed``).

``--spec`` scores and shields with a user's STL spec file instead of the scenario's.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from envs.mpe.expert import expert_policy
from envs.scenarios import get_scenario
from envs.specs import spec_path
from stlmarl.stl import Spec, load_spec

#: policy name -> expert_policy keywords (None: random allowed actions), per scenario
REFERENCES: dict[str, dict[str, dict | None]] = {
    "simple_coordination2": {"expert": {}, "random": None},
    "simple_spread2": {
        "expert": {},
        "local": {"local": True},
        "nearest": {"local": True, "free": False},
        "random": None,
    },
}
COLUMNS = ("visited_first", "covered_second", "collisions", "stl_return")


def scripted(make_env: Callable, keywords: dict) -> tuple[Callable, Callable]:
    """``(policy, make)``: ``make(**kw)`` builds an env with ``make_env`` and binds the expert to
    it (the evaluation builds its own env), ``policy(observations)`` is that expert's action."""
    bound: dict[str, Callable] = {}

    def make(**kwargs):
        env = make_env(**kwargs)
        bound["policy"] = expert_policy(env, **keywords)
        return env

    def policy(observations: dict) -> dict[str, int]:
        return bound["policy"](observations)

    return policy, make


def reference_envs(scenario: str, n_agents: int, spec_file: str | Path | None = None) -> tuple[Callable, Spec]:
    """``(make_env, spec)``: ``make_env(**kw)`` builds the scenario with ``n_agents`` on
    ``spec_file`` (default: the scenario's own), and ``spec`` is that file loaded."""
    if scenario not in REFERENCES:
        raise ValueError(f"scenario: one of {list(REFERENCES)}, got {scenario!r}")
    named = get_scenario(scenario)
    spec_file = spec_file or spec_path(named.spec)

    def make_env(**kwargs):
        return named.make_env(N=n_agents, spec=spec_file, **kwargs)

    return make_env, load_spec(spec_file)


def scored(policy: Callable, make_env: Callable, spec: Spec, episodes: int, scenario: str) -> dict[str, float]:
    """``{metric: mean over the episodes}`` (:data:`COLUMNS`) of ``policy`` run through the
    training's evaluation, under the shield, on its held-out episodes of ``scenario``."""
    from stlmarl.rllib.evaluation import evaluate  # torch and RLlib: after the flags

    flags = get_scenario(scenario).flags  # the stages COLUMNS reads
    result = evaluate(policy, make_env, spec, shield_spec=spec, episodes=episodes, record_episode=None, flags=flags)
    return {key: float(np.mean([e[key] for e in result.episodes])) for key in COLUMNS}


def references(
    scenario: str, *, n_agents: int = 3, episodes: int = 50, seed: int = 0, spec_file: str | Path | None = None
) -> dict[str, dict[str, float]]:
    """``{policy: {metric: mean over the episodes}}`` for the scenario's references (module
    docstring), under the shield, on the training evaluation's held-out episodes."""
    from stlmarl.rllib.evaluation import random_policy  # torch and RLlib: after the flags

    make_env, spec = reference_envs(scenario, n_agents, spec_file)
    table = {}
    for name, keywords in REFERENCES[scenario].items():
        if keywords is None:
            policy, make = random_policy(make_env().action_space("agent_0").n, seed=seed), make_env
        else:
            policy, make = scripted(make_env, keywords)
        table[name] = scored(policy, make, spec, episodes, scenario)
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", choices=sorted(REFERENCES), default="simple_spread2")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--N", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="the random policy's draws")
    parser.add_argument("--spec", help="a user's STL spec file (default: the scenario's)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.N < 1:
        parser.error(f"--episodes and --N must be positive, got {args.episodes} and {args.N}")
    table = references(args.scenario, n_agents=args.N, episodes=args.episodes, seed=args.seed, spec_file=args.spec)
    print(f"{args.scenario}, N={args.N}, {args.episodes} held-out episodes, under the shield:")
    print("| reference | visited first | covered second | collisions | STL return |")
    print("| --- | --- | --- | --- | --- |")
    for name, row in table.items():
        print(
            f"| {name} | {row['visited_first']:.1%} | {row['covered_second']:.1%} | "
            f"{row['collisions']:.2f} | {row['stl_return']:+.1f} |"
        )


if __name__ == "__main__":
    main()
