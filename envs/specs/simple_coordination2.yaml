# STL specification of MPE Simple Coordination II (the paper's "MPE Testbed"): agent i visits
# its own first-stage landmark, then covers its own second-stage landmark, without collisions.
# Signals are per-agent arrays [n_agents, steps]; episodes are 25 steps, so the 25-step window is
# the whole episode so far. Why each formula, weight and payment is as it is, with the measurements
# behind it: docs/mpe_training_history.md ("The specs' notes").
name: simple_coordination2
description: Paired agents and landmarks, two stages, no collisions.
window: 25
bias: 0.0
shield:
  gamma: 1.0
  backup: brake     # what an agent can always fall back on: brake (to rest, fastest) or coast (envs.mpe.model)
constants:
  H: 24             # the paper's T over a 25-step episode
  eps_1: 0.1        # "visited" radius, first stage [world units]
  eps_2: 0.1        # "covered" radius, second stage
  K: 20.0           # settle_second's slope [1 / world unit]: saturates 1/K = 0.05 from the disc's edge
  M: 3.0            # more than any distance in [-1, 1]^2 (2.83)
  D_safe: 0.3       # the least centre distance between agents (two agent radii of 0.15)
signals:
  dist_first: distance from agent i to its first-stage landmark
  dist_second: distance from agent i to its second-stage landmark
  visited_first: 1 once agent i's first-stage landmark has been visited in this episode, else 0
  dist_nearest_agent: distance from agent i to the nearest other agent (+inf if alone)
  brake_gap: the least distance between the hull of agent i's braking path and another agent's, +inf if alone (envs.mpe.model; never more than dist_nearest_agent)
formulas:
  - name: visit_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (dist_first <= eps_1)
    description: "agent i comes within eps_1 of its own first-stage landmark at some step (the paper's phi_i1)"
  - name: cover_second
    role: task
    weight: 10.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((dist_second <= eps_2) and (M * (visited_first - 0.5) >= 0))
    description: "agent i ends within eps_2 of its own second-stage landmark, having visited the first (the paper's F G[0,T]), paid as it accrues"
  - name: settle_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((K * (eps_2 - dist_second) >= 0) and (M * (visited_first - 0.5) >= 0))
    description: "the same requirement, its predicate scaled by K and clipped at 1, so it pays for ending covered, with a slope only near the disc's edge"
  - name: first_before_second
    role: task
    weight: 1.0
    clip: 1.5
    paid: progress
    formula: always[0, H] ((dist_second <= eps_2) -> (M * (visited_first - 0.5) >= 0))
    description: "no second-stage landmark before the first (the paper's requirement (4)), the flag's side scaled to +-M/2"
  - name: no_collision
    role: safety
    weight: 0.2
    clip: 1.0
    formula: always[0, H] (brake_gap >= D_safe)
    description: "agent i's braking path stays D_safe from every other agent's (the shield's barrier; with shield.backup coast: coast_gap, the coasting capsules')"
