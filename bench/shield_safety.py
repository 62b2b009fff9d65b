"""The shield's guarantee, measured: collisions, fallbacks, barriers and arrivals per policy.

How to run:  .venv/bin/python -m bench.shield_safety [--episodes 200] [--backends compiled highway]
[--scenarios traffic_jam mpe] [--backups brake coast] [--checkpoint simple_coordination2=runs/<run>/checkpoint_final]

For Traffic-jam and Traffic-jam Expansion, on fixed seeds 0..episodes-1, six policies: uniformly
random over all actions without the shield (the baseline), uniformly random over the actions the
shield allows, three "go" policies with the shield: ``go`` takes the fastest allowed
throttle, ``go-open`` first heads for the open lane (right), then the fastest allowed throttle,
``aggressive`` changes lanes whenever one is allowed (half the time), else the fastest throttle;
``expert`` is the scripted zipper merge of :mod:`envs.traffic_jam.expert` (the upper reference).
Prints the share of episodes with a collision, the arrival rate, the shield's fallbacks and the
least signed barrier value seen (negative: a barrier was violated at some step; the invariant
itself is tested in tests/envs/test_traffic_jam_shield.py).

For Simple Coordination II and Simple Spread II (3 and 4 agents), on the held-out seeds
(evaluation's, ``EVAL_SEED_BASE + k``): uniformly random over the allowed actions, the scripted
expert of :mod:`envs.mpe.expert`, and a trained policy per ``--checkpoint`` (greedy; N = 3 only,
what it was trained on), each with no shield, the coasting shield and the braking shield (the
spec's ``shield.backup``, :mod:`envs.mpe.model`). Prints the share of episodes with a collision
(agents touching), of agents that visited their stage-1 landmark and of agents covering their
stage-2 landmark at the end, and the shield's fallbacks. The team bound (what the team can
reach at all, ``D_safe`` apart) is ``bench.mpe_reachability``'s.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from envs import traffic_jam
from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy as mpe_expert_policy
from envs.mpe.model import spec_with_backup
from envs.scenarios import get_scenario
from envs.traffic_jam.config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT
from envs.traffic_jam.expert import expert_policy


def choose(policy: str, env, agent: str, obs, rng) -> int:
    n_actions = env.action_space(agent).n
    if policy == "random":
        return int(rng.integers(n_actions))
    allowed = np.flatnonzero(obs["action_mask"])
    if policy == "random-shielded":
        return int(rng.choice(allowed))
    core = env.env.core
    i = env.env.agent_index[agent]
    if policy == "go-open" and core.snapshot().target_lane[i] != core.config["open_lane"] and LANE_RIGHT in allowed:
        return LANE_RIGHT
    changes = [a for a in allowed if a in (LANE_LEFT, LANE_RIGHT)]
    if policy == "aggressive" and changes and rng.random() < 0.5:  # cut-ins whenever allowed
        return int(rng.choice(changes))
    throttles = [a for a in allowed if a > BRAKE]
    if throttles:
        return int(max(throttles, key=lambda a: core.config["throttle_levels"][a - BRAKE - 1]))
    return KEEP if KEEP in allowed else int(allowed[0])


def run(factory, policy: str, episodes: int, backend: str = "compiled") -> dict:
    shielded = policy != "random"
    env = factory(shield=shielded, backend=backend)
    expert = expert_policy(env) if policy == "expert" else None
    collided = arrived = agents = 0
    for seed in range(episodes):
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        while env.agents:
            if expert is not None:
                obs, *_ = env.step(expert(obs))
                continue
            obs, *_ = env.step({a: choose(policy, env, a, obs[a], rng) for a in env.agents})
        core = env.env.core if shielded else env.core
        collided += core.collision
        arrived += int(core.arrived.sum())
        agents += core.n_agents
    out = {"collision episodes": collided / episodes, "arrival rate": arrived / agents}
    if shielded:
        total = env.shield.total
        out.update(fallbacks=total.fallbacks, steps=total.steps, min_barrier=total.min_barrier)
    return out


#: the shield settings of the MPE rows: none, or the shield with that backup
MPE_SHIELDS = ("none", "coast", "brake")
MPE_MODULES = {"simple_coordination2": simple_coordination2, "simple_spread2": simple_spread2}


def run_mpe(name: str, n: int, policy: str, shield: str, *, episodes: int, spec_file: Path) -> dict:
    """One MPE row: ``policy`` is ``random`` or ``expert``; ``shield`` one of :data:`MPE_SHIELDS`
    (``spec_file``: the scenario's spec with that backup)."""
    from stlmarl.rllib.evaluation import EVAL_SEED_BASE

    shielded = shield != "none"
    env = MPE_MODULES[name].parallel_env(N=n, shield=shielded, spec=str(spec_file))
    expert = mpe_expert_policy(env) if policy == "expert" else None
    collided = visited = covered = 0
    for k in range(episodes):
        seed = EVAL_SEED_BASE + k
        rng = np.random.default_rng(seed)
        obs, infos = env.reset(seed=seed)
        while env.agents:
            if expert is not None:
                actions = expert(obs)
            else:
                allowed = {a: np.flatnonzero(obs[a]["action_mask"]) if shielded else np.arange(5) for a in env.agents}
                actions = {a: int(rng.choice(allowed[a])) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
        collided += any(info["crashed"] for info in infos.values())
        visited += sum(info["visited_first"] for info in infos.values())
        covered += sum(info["covered_second"] for info in infos.values())
    out = {"collision episodes": collided / episodes, "visited": visited / (n * episodes)}
    out["covered"] = covered / (n * episodes)
    if shielded:
        out.update(fallbacks=env.shield.total.fallbacks, steps=env.shield.total.steps)
    return out


def run_trained(name: str, checkpoint: str, shield: str, episodes: int, spec_file: Path) -> dict:
    """A trained policy's row (greedy, N = 3; :func:`stlmarl.rllib.evaluation.evaluate`)."""
    from stlmarl.rllib.evaluation import evaluate, load_modules
    from stlmarl.stl import load_spec

    spec = load_spec(spec_file)
    scenario = get_scenario(name)
    result = evaluate(
        load_modules(checkpoint),
        lambda **extra: scenario.make_env(spec=str(spec_file), **extra),
        spec,
        shield_spec=spec if shield != "none" else None,
        episodes=episodes,
        record_episode=None,
        flags=scenario.flags,
    )
    m = result.metrics()
    out = {"collision episodes": 1.0 - m["safety_rate"], "visited": m["visited_first"], "covered": m["covered_second"]}
    if shield != "none":
        out.update(fallbacks=int(sum(e["shield/fallbacks"] for e in result.episodes)), steps=None)
    return out


def main_mpe(episodes: int, backups: list[str], checkpoints: dict[str, str]) -> None:
    print(
        f"{'scenario':21s} {'N':>2s} {'policy':11s} {'shield':6s} {'collisions':>10s} {'visited':>8s} "
        f"{'covered':>8s} {'fallbacks':>12s}"
    )
    shields = [s for s in MPE_SHIELDS if s == "none" or s in backups]
    with tempfile.TemporaryDirectory() as folder:
        for name in MPE_MODULES:
            shipped = get_scenario(name).spec_path
            specs = {s: spec_with_backup(shipped, "brake" if s == "none" else s, folder) for s in shields}
            rows = [(n, policy) for n in (3, 4) for policy in ("random", "expert")]
            if name in checkpoints:
                rows.insert(2, (3, "trained"))
            for n, policy in rows:
                for shield in shields:
                    if policy == "trained":
                        r = run_trained(name, checkpoints[name], shield, episodes, specs[shield])
                    else:
                        r = run_mpe(name, n, policy, shield, episodes=episodes, spec_file=specs[shield])
                    fallbacks = (
                        "-"
                        if "fallbacks" not in r
                        else f"{r['fallbacks']}" + (f"/{r['steps']}" if r["steps"] is not None else "")
                    )
                    print(
                        f"{name:21s} {n:2d} {policy:11s} {shield:6s} {r['collision episodes']:10.1%} "
                        f"{r['visited']:8.1%} {r['covered']:8.1%} {fallbacks:>12s}",
                        flush=True,
                    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument(
        "--backends", nargs="+", choices=("compiled", "highway"), default=["compiled"],
        help="Traffic-jam backends to run (several: each row once per backend, to compare them)",
    )  # fmt: skip
    parser.add_argument("--scenarios", nargs="+", choices=("traffic_jam", "mpe"), default=["traffic_jam", "mpe"])
    parser.add_argument(
        "--backups", nargs="+", choices=("brake", "coast"), default=["coast", "brake"],
        help="MPE: the particle shield's backups to compare (each row also without the shield)",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoint", action="append", default=[], metavar="SCENARIO=PATH",
        help="MPE: a trained policy's checkpoint to add as a row (repeatable; N = 3)",
    )  # fmt: skip
    args = parser.parse_args()
    checkpoints = dict(item.split("=", 1) for item in args.checkpoint)
    unknown = sorted(set(checkpoints) - set(MPE_MODULES))
    if unknown or any("=" not in item for item in args.checkpoint):
        parser.error(f"--checkpoint takes SCENARIO=PATH with SCENARIO in {sorted(MPE_MODULES)}; got {args.checkpoint}")
    if "mpe" in args.scenarios:
        main_mpe(args.episodes, args.backups, checkpoints)
    if "traffic_jam" not in args.scenarios:
        return
    print(
        f"{'scenario':12s} {'policy':16s} {'backend':9s} {'collisions':>10s} {'arrivals':>9s} {'fallbacks':>14s} "
        f"{'min barrier':>11s}"
    )
    for name, factory in (("traffic_jam", traffic_jam.parallel_env), ("expansion", traffic_jam.expansion_parallel_env)):
        for policy in ("random", "random-shielded", "go", "go-open", "aggressive", "expert"):
            for backend in args.backends:
                r = run(factory, policy, args.episodes, backend)
                fallbacks = f"{r['fallbacks']}/{r['steps']}" if "fallbacks" in r else "-"
                barrier = f"{r['min_barrier']:.3f}" if "min_barrier" in r else "-"
                print(
                    f"{name:12s} {policy:16s} {backend:9s} {r['collision episodes']:10.1%} {r['arrival rate']:9.1%} "
                    f"{fallbacks:>14s} {barrier:>11s}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
