# STL specification of MPE Simple Spread II (paper, "MPE Testbed"): landmark i of each stage must
# be covered by some agent (agents infer who covers what), first stage before second, no collisions.
# Signals are per-agent arrays [n_agents, steps] (agent i answers for landmark i); episodes are 25
# steps, so the window is the whole episode so far. Weights and constants are ours.
name: simple_spread2
description: Unassigned landmarks, two stages, no collisions.
window: 25
bias: 0.0
constants:
  H: 24
  eps_1: 0.1
  eps_2: 0.1
  D_safe: 0.3
signals:
  cover_first: min over agents j of the distance from j to first-stage landmark i
  cover_second: min over agents j of the distance from j to second-stage landmark i
  visited_first: 1 once first-stage landmark i has been covered in this episode, else 0
  dist_nearest_agent: distance from agent i to the nearest other agent (+inf if alone)
formulas:
  - name: visit_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (cover_first <= eps_1)
  - name: cover_second
    role: task
    weight: 1.0
    formula: eventually[0, H] always[0, H] (cover_second <= eps_2)
  - name: first_before_second
    role: task
    weight: 1.0
    clip: 1.0
    formula: always[0, H] ((cover_second <= eps_2) -> (visited_first >= 0.5))
  - name: no_collision
    role: safety
    weight: 1.0
    clip: 1.0
    formula: always[0, H] (dist_nearest_agent >= D_safe)
