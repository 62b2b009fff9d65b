"""STL engine demo: the paper's Traffic-jam specification scoring a scripted episode.

How to run:  python -m jobs.stl_demo [--spec envs/specs/traffic_jam.yaml] [--every 10]

Until training lands, this is the platform's main job. Three
vehicles approach broken-down cars that block lanes 0-2 at x = 200 m; lane 3 is open. Agent 0
drives straight through the open lane at 10 m/s (too fast past the stopped cars beside it for
phi_i1, which counts the leaders in the neighbouring lanes too), agent 1 brakes, waits and merges
behind it, agent 2 keeps its speed and runs into the blockage. The scripted kinematics give the
spec's signals step by step, computed by the Traffic-jam env's own signal functions; a
:class:`stlmarl.metrics.EpisodeScore` keeps the last L steps per agent and gives each agent's STL
reward ``sum_j c_j rho(phi_j, w, 0) + b`` at every step (with the formulas paid ``at_end`` or as
``progress``), as training does.

Results to expect: STL returns of about 298 (agent 0), 30 (agent 1) and -1582 (agent 2); every
agent violates safe_distance at some window, only agent 2 violates bounded_wait. The last lines
show how a malformed formula is rejected with its line and column.
"""

from __future__ import annotations

import argparse

import numpy as np

from envs.specs import spec_path
from envs.traffic_jam import scene
from stlmarl.metrics import EpisodeScore
from stlmarl.stl import STLSyntaxError, load_spec, parse

DT = 0.5  # seconds per step
LENGTH = 5.0  # vehicle length [m]
OBSTACLE_X = 200.0
OPEN_LANE = 3
LANE_WIDTH = 4.0
DEST_X = 320.0
STEPS = 100


def scripted_episode() -> dict[str, np.ndarray]:
    """Positions, lanes and speeds of the 3 agents, each ``[3, STEPS]``."""
    speed = np.zeros((3, STEPS))
    lane = np.zeros((3, STEPS), dtype=int)
    x = np.zeros((3, STEPS))
    x0, lanes0 = np.array([150.0, 140.0, 110.0]), np.array([3, 2, 1])
    for t in range(STEPS):
        speed[0, t] = 10.0
        speed[1, t] = 10.0 if t < 4 else (4.0 if t < 9 else (0.0 if t < 20 else 8.0))  # brake, wait, go
        speed[2, t] = 10.0 if x0[2] + 10.0 * DT * t < OBSTACLE_X - LENGTH else 0.0  # stops only at contact
        lane[:, t] = lanes0
        if t >= 20:
            lane[1, t] = OPEN_LANE  # merges once agent 0 has passed
    x[:, 0] = x0
    for t in range(1, STEPS):
        x[:, t] = np.minimum(x[:, t - 1] + speed[:, t - 1] * DT, DEST_X)
    return {"x": x, "lane": lane, "speed": speed}


def signals_at(ep: dict[str, np.ndarray], t: int, wait: np.ndarray) -> dict[str, np.ndarray]:
    """The spec's signals for every agent at step ``t``, by the env's own definitions
    (:func:`envs.traffic_jam.scene.stl_signals` on a snapshot of the scripted scene)."""
    x, lane, v = ep["x"][:, t], ep["lane"][:, t], ep["speed"][:, t]
    blocked = np.array([0, 1, 2])
    lanes = np.concatenate([lane, blocked])
    snap = scene.Snapshot(
        position=np.stack([np.concatenate([x, np.full(3, OBSTACLE_X)]), lanes * LANE_WIDTH], axis=-1),
        speed=np.concatenate([v, np.zeros(3)]),
        heading=np.zeros(6),
        acceleration=np.zeros(6),
        lane=lanes,
        length=np.full(6, LENGTH),
        width=np.full(6, 2.0),
        is_agent=np.arange(6) < 3,
        active=np.ones(6, dtype=bool),
        crashed=np.zeros(6, dtype=bool),
        target_speed=np.concatenate([v, np.zeros(3)]),
        target_lane=lanes,
        destination=np.tile([DEST_X, OPEN_LANE * LANE_WIDTH], (3, 1)),
        wait=wait,
        p_road=np.array([OBSTACLE_X, OPEN_LANE * LANE_WIDTH]),
        lanes_count=4,
        lane_width=LANE_WIDTH,
    )
    return scene.stl_signals(snap)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=str(spec_path("traffic_jam")), help="STL spec YAML file")
    parser.add_argument("--every", type=int, default=10, help="print every N steps")
    args = parser.parse_args(argv)

    spec = load_spec(args.spec)
    print(f"spec {spec.name!r}: window L={spec.window}, bias b={spec.bias}, {len(spec.formulas)} formulas")
    for f in spec.formulas:
        paid = "" if f.paid == "every_step" else f" (paid {f.paid})"
        print(f"  [{f.role:6s}] c={f.weight:<5g} {f.name}{paid}: {' '.join(f.formula.text.split())}")

    episode = scripted_episode()
    agents = [f"agent_{i}" for i in range(3)]
    score = EpisodeScore(spec, agents, record_robustness=True)  # the rewards training pays
    wait = np.zeros(3, dtype=int)
    worst = {f.name: np.full(3, np.inf) for f in spec.formulas}
    print(f"\n{'step':>4s}  " + "  ".join(f"{agent + ' reward':>15s}" for agent in agents))
    for t in range(STEPS):
        near = np.abs(episode["x"][:, t] - OBSTACLE_X) <= spec.constants["L_road"]
        wait = np.where(near & (episode["speed"][:, t] <= 0.5), wait + 1, wait)
        signals = signals_at(episode, t, wait)
        infos = {a: {"stl_signals": {n: v[i] for n, v in signals.items()}} for i, a in enumerate(agents)}
        before = score.stl_return.copy()
        score.step(infos, agents if t == STEPS - 1 else ())
        reward = score.stl_return - before
        for name, rho in score.robustness_history[-1].items():
            worst[name] = np.minimum(worst[name], rho)
        if t % args.every == 0 or t == STEPS - 1:
            print(f"{t:4d}  " + "  ".join(f"{r:15.2f}" for r in reward))

    returns = ", ".join(f"{a} {r:.1f}" for a, r in zip(agents, score.stl_return, strict=True))
    print(f"\nSTL return over {STEPS} steps: {returns}")
    print("worst window robustness per formula (>= 0: satisfied on every window):")
    for name, rho in worst.items():
        print(f"  {name:26s} " + "  ".join(f"{v:9.2f}" for v in rho))

    print("\na malformed formula is rejected with its location:")
    try:
        parse("always[0, H] (dist_front >= eps_1 and", spec.constants)
    except STLSyntaxError as err:
        print(err)


if __name__ == "__main__":
    main()
