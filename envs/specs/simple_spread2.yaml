# STL specification of MPE Simple Spread II (the paper's "MPE Testbed"): the agents visit every
# first-stage landmark, then cover every second-stage landmark, without collisions. Row i of the
# landmark formulas is landmark i (covered by whoever), of the agent formulas agent i; agents are
# credited with difference rewards (credit: difference). Why each formula, weight and payment is
# as it is, with the measurements behind it: docs/mpe_training_history.md ("The specs' notes").
name: simple_spread2
description: Unassigned landmarks, two stages, no collisions.
window: 25
bias: 0.0
credit: difference
shield:
  gamma: 1.0
  backup: brake     # what an agent can always fall back on: brake (to rest, fastest) or coast (envs.mpe.model)
constants:
  H: 24
  eps_1: 0.1
  eps_2: 0.1
  K: 20.0           # settle_second's slope [1 / world unit]: saturates 1/K = 0.05 from the disc's edge
  M: 3.0            # more than any distance in [-1, 1]^2 (2.83)
  D_safe: 0.3
signals:
  cover_first: min over agents j of the distance from j to first-stage landmark i
  cover_second: min over agents j of the distance from j to second-stage landmark i
  visited_first: 1 once first-stage landmark i has been covered in this episode, else 0
  nearest_first: distance from agent i to its nearest first-stage landmark (at most 3)
  nearest_second: distance from agent i to its nearest second-stage landmark whose first-stage partner has been visited (3 if none; at most 3)
  dist_nearest_agent: distance from agent i to the nearest other agent (+inf if alone)
  brake_gap: the least distance between the hull of agent i's braking path and another agent's, +inf if alone (envs.mpe.model; never more than dist_nearest_agent)
formulas:
  - name: visit_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (cover_first <= eps_1)
    description: "first-stage landmark i is visited, by any agent, at some step"
  - name: reach_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (nearest_first <= eps_1)
    description: "agent i comes within eps_1 of its nearest first-stage landmark at some step"
  - name: end_near_second
    role: task
    weight: 5.0
    paid: progress
    formula: eventually[0, H] always[0, H] (nearest_second <= eps_2)
    description: "agent i ends within eps_2 of its nearest open second-stage landmark, paid as it accrues"
  - name: settle_near_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] (K * (eps_2 - nearest_second) >= 0)
    description: "the same requirement, scaled by K and clipped at 1, so it pays for ending there"
  - name: cover_second
    role: task
    weight: 10.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((cover_second <= eps_2) and (M * (visited_first - 0.5) >= 0))
    description: "second-stage landmark i ends covered, by any agent, after its first-stage partner was visited"
  - name: settle_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((K * (eps_2 - cover_second) >= 0) and (M * (visited_first - 0.5) >= 0))
    description: "the same requirement, scaled by K and clipped at 1"
  - name: first_before_second
    role: task
    weight: 1.0
    clip: 1.5
    paid: progress
    formula: always[0, H] ((cover_second <= eps_2) -> (M * (visited_first - 0.5) >= 0))
    description: "no second-stage landmark i covered before its first-stage partner is visited (the paper's requirement (4))"
  - name: no_collision
    role: safety
    weight: 0.2
    clip: 1.0
    formula: always[0, H] (brake_gap >= D_safe)
    description: "agent i's braking path stays D_safe from every other agent's (the shield's barrier; with shield.backup coast: coast_gap, the coasting capsules')"
