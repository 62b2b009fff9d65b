"""Can the training's actor network hold the MPE references? Each is cloned into it and scored.

How to run:  .venv/bin/python -m bench.mpe_clone [--scenario simple_spread2] [--demos 2400] [--hidden 64 64]

MAPPO's version-5 Simple Spread II policies end where the nearest-goal rule ends
(docs/scenarios/mpe.md), below the local rule and the expert. That is either the network (its actor cannot
express the better rules) or the learning (it does not find them). This tells which: every
scripted reference of :data:`bench.mpe_references.REFERENCES` (the random floor aside) is run
under the shield for ``--demos`` episodes on the demonstration seeds ``0 .. demos - 1``; an
actor of MAPPO's shape (:func:`stlmarl.rllib.mappo.mlp`, tanh, ``--hidden``; the training's
default 64 x 64) is fitted to its actions by masked cross-entropy (``masked_logits``, as the
module masks); and the clone, acting greedily, runs through the training's own evaluation
(:func:`stlmarl.rllib.evaluation.evaluate`: the held-out seeds ``2**31 + k``, the shield, the
spec's STL return). Agreement is the share of the clone's greedy actions equal to the
reference's on ``--demos // 10`` further episodes (seeds ``demos ..``), never trained on.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from bench.mpe_references import REFERENCES, reference_envs, scored
from envs.mpe.expert import expert_policy

Demonstrations = tuple[np.ndarray, np.ndarray, np.ndarray]  # observations [T, D], masks [T, A], actions [T]


def demonstrations(make_env: Callable, keywords: dict, seeds: range) -> Demonstrations:
    """Every agent-step of ``expert_policy(env, **keywords)`` under the env's shield (``make_env()``
    must return a shielded env) on the episodes ``seeds``: its view, its action mask, its action."""
    env = make_env()
    policy = expert_policy(env, **keywords)
    views, masks, actions = [], [], []
    for seed in seeds:
        observations, _ = env.reset(seed=seed)
        while env.agents:
            chosen = policy(observations)
            for agent, obs in observations.items():
                views.append(obs["observation"])
                masks.append(obs["action_mask"])
                actions.append(chosen[agent])
            observations, *_ = env.step(chosen)
    env.close()
    return np.asarray(views, np.float32), np.asarray(masks, np.float32), np.asarray(actions, np.int64)


def clone(demos: Demonstrations, hidden: tuple[int, ...], *, epochs: int = 40, seed: int = 0):
    """An actor of MAPPO's shape fitted to ``demos`` (Adam, lr 1e-3, minibatches of 256):
    ``net(views [B, D]) -> logits [B, A]``, masked as the training's module masks them."""
    import torch

    from stlmarl.rllib.mappo import masked_logits, mlp

    torch.manual_seed(seed)
    views, masks, actions = (torch.as_tensor(a) for a in demos)
    net = mlp(views.shape[1], hidden, masks.shape[1], "tanh", 0.01)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(epochs):
        for batch in torch.randperm(len(views)).split(256):
            loss = torch.nn.functional.cross_entropy(masked_logits(net(views[batch]), masks[batch]), actions[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return net


def greedy_actions(net, views: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """``[B]``: the clone's most likely allowed action for each of ``views`` ``[B, D]``."""
    import torch

    from stlmarl.rllib.mappo import masked_logits

    with torch.no_grad():
        logits = net(torch.as_tensor(views, dtype=torch.float32))
        return masked_logits(logits, torch.as_tensor(masks, dtype=torch.float32)).argmax(dim=1).numpy()


def greedy(net) -> Callable[[dict], dict[str, int]]:
    """The clone as an evaluation policy: each agent's most likely allowed action."""

    def act(observations: dict) -> dict[str, int]:
        agents = list(observations)
        views = np.stack([observations[a]["observation"] for a in agents])
        best = greedy_actions(net, views, np.stack([observations[a]["action_mask"] for a in agents]))
        return {agent: int(action) for agent, action in zip(agents, best, strict=True)}

    return act


def agreement(net, demos: Demonstrations) -> float:
    """The share of ``demos``' agent-steps where the clone's greedy action is the reference's."""
    views, masks, actions = demos
    return float(np.mean(greedy_actions(net, views, masks) == actions))


def clones(
    scenario: str, *, n_agents: int = 3, demos: int = 2400, hidden: tuple[int, ...] = (64, 64), episodes: int = 50
) -> dict[str, dict[str, float]]:
    """``{reference: {"agreement", *COLUMNS}}``: each scripted reference's clone (module docstring)."""
    make_env, spec = reference_envs(scenario, n_agents)

    def shielded():
        return make_env(shield=True)

    table = {}
    for name, keywords in REFERENCES[scenario].items():
        if keywords is None:  # the random floor: nothing to clone
            continue
        net = clone(demonstrations(shielded, keywords, range(demos)), hidden)
        held_out = demonstrations(shielded, keywords, range(demos, demos + max(demos // 10, 1)))
        table[name] = {"agreement": agreement(net, held_out), **scored(greedy(net), make_env, spec, episodes, scenario)}
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", choices=sorted(REFERENCES), default="simple_spread2")
    parser.add_argument("--demos", type=int, default=2400, help="demonstration episodes per reference")
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="the actor's layer widths")
    parser.add_argument("--episodes", type=int, default=50, help="held-out evaluation episodes")
    parser.add_argument("--N", type=int, default=3)
    args = parser.parse_args(argv)
    if min(args.demos, args.episodes, args.N, *args.hidden) < 1:
        parser.error(f"--demos, --episodes, --N and --hidden must be positive, got {vars(args)}")
    hidden = tuple(args.hidden)
    table = clones(args.scenario, n_agents=args.N, demos=args.demos, hidden=hidden, episodes=args.episodes)
    print(
        f"{args.scenario}, N={args.N}: clones ({' x '.join(map(str, hidden))} tanh) of {args.demos} demonstration "
        f"episodes, greedy on {args.episodes} held-out episodes, under the shield:"
    )
    print("| clone of | agreement | visited first | covered second | collisions | STL return |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, row in table.items():
        print(
            f"| {name} | {row['agreement']:.1%} | {row['visited_first']:.1%} | {row['covered_second']:.1%} | "
            f"{row['collisions']:.2f} | {row['stl_return']:+.1f} |"
        )


if __name__ == "__main__":
    main()
