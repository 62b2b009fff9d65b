# STL specification of MPE Simple Coordination II (paper, "MPE Testbed"): agent i visits its own
# first-stage landmark, then covers its own second-stage landmark, without collisions.
# Signals are per-agent arrays [n_agents, steps]; one env step per sample; episodes are 25 steps,
# so the 25-step window is the whole episode so far. Weights and constants are ours.
name: simple_coordination2
description: Paired agents and landmarks, two stages, no collisions.
window: 25
bias: 0.0
shield:
  # The CBF condition h(x') >= (1 - gamma) h(x) with gamma = 1: the next coast gap >= D_safe. The
  # particle model is exact (envs/mpe/model.py), so no margin for model error is needed; a smaller
  # gamma makes agents near each other crawl (each answers for half the gap, so its own move
  # counts twice).
  gamma: 1.0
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
  coast_gap: the least distance between agent i's coasting capsule and another agent's, +inf if alone (envs.mpe.model; never more than dist_nearest_agent)
formulas:
  # phi_i1: eventually visit the first-stage landmark.
  - name: visit_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (dist_first <= eps_1)
  # phi_i2: eventually stay at the second-stage landmark (the paper's F G[0,T]), judged at the
  # episode's last step, over the window that ends there (25 of its 26 samples). Paid every step,
  # over a window that reaches the present step, it would read "be there now" (G only sees the
  # steps so far): rho = eps_2 - distance now, distance shaping, whatever the formula says. Trained
  # on that (MAPPO, 300k and 750k env steps), agents beat the scripted expert's STL return and
  # ended a median 0.45 from the landmark, covering 1-5%: ending at 0.05 rather than 0.45 was worth
  # about 1 of a return of -15. Paid at_end instead (weight 25, clip 1), MAPPO learnt nothing in
  # 180k env steps (visited 4-9%, covered 0%): one sparse term of +-25 drowned the others. Paid
  # as progress, the end value 10 * rho accrues step by step (stlmarl.stl.spec: potential-based
  # shaping), so an agent is paid for closing in, and the episode's total is the end value.
  # The conjunct (M * (visited_first - 0.5) >= 0) makes it the task's "covered": it is -M/2
  # until the visit, so before it the robustness is min(eps_2 - d, -M/2), flat wherever the
  # second landmark is within M/2 + eps_2, and after it eps_2 - d. Without it, the weight-10 pull
  # towards the second landmark acted from the first step and competed with the stage-1 goal.
  # With it, first_before_second paid as progress and no_collision at weight 0.2 (MAPPO, seeds
  # 0-2, 300k env steps, greedy, 50 held-out episodes): visited 79-81%, covered 7-9%, the scripted
  # expert's STL return; before these three changes 42-77% and 1-5% (docs/mpe_training_history.md).
  - name: cover_second
    role: task
    weight: 10.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((dist_second <= eps_2) and (M * (visited_first - 0.5) >= 0))
  # The cover term's robustness values the final distance linearly: ending 0.2 rather than
  # 0.05 from the landmark cost 1.5 of an agent's -13, and trained on it (MAPPO, seeds 0-2, 300k
  # env steps, greedy) Simple Coordination II agents visited 79-81% and ended just outside the
  # disc, covering 7-9% (the scripted expert 36%). settle_second is the same requirement with the
  # predicate's robustness scaled by K and clipped at 1: +1 within eps_2 - 1/K of the landmark,
  # -1 from eps_2 + 1/K on and before the visit, and its sign the cover's (positive exactly when
  # covered). Paid as progress, ending covered rather than just outside is worth 2 x 5 = 10; the
  # cover term still pulls from afar. With it (same runs): visited 82-86%, covered 35-40%, and
  # the STL return above the expert's (docs/scenarios/mpe.md).
  - name: settle_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((K * (eps_2 - dist_second) >= 0) and (M * (visited_first - 0.5) >= 0))
  # Requirement (4), stated in the paper's text only: no second-stage landmark before the first.
  # The flag's side of the implication is scaled to +-M/2 and the formula clipped at M/2 (M:
  # more than any distance in the arena). Then, once visited, its robustness is the constant M/2:
  # it no longer pays for distance to the second landmark. With the plain (visited_first >= 0.5),
  # +-0.5, and clip 1 it paid up to 1 per step for staying 0.6-1.1 away from it, cancelling
  # cover_second's pull there: trained on it, agents visited their first landmark (69%) and hovered
  # (0% covering the second, Simple Coordination II, 300k env steps). Before the visit it still
  # pays for staying away from the second landmark (up to M/2), as the requirement intends, and
  # its sign is unchanged: negative exactly when the second is within eps_2 before the visit.
  # Paid as progress, once in all (its end value, within +-M/2): a formula about the whole
  # episode, over a window that grows from the reset, is the minimum so far, so paid every step a
  # violation at step t was paid 25 - t times, and never nearing the second landmark up to
  # 25 * M/2. That paid agents to stay put: random allowed actions scored 20.8 per agent on it,
  # the scripted expert 18.2.
  - name: first_before_second
    role: task
    weight: 1.0
    clip: 1.5
    paid: progress
    formula: always[0, H] ((dist_second <= eps_2) -> (M * (visited_first - 0.5) >= 0))
  # phi_i3: keep the safe distance to every other agent. The paper writes
  # always |p_i - p_j| >= D_safe. A particle is a damped double integrator: the action changes its
  # velocity, not its next position, so no shield can keep a pure distance one step at a time (an
  # agent cannot stop within a step). We use the braking-distance form, as phi_i1 of Traffic-jam
  # does: coast_gap is the distance between the segments two agents would slide along if neither
  # pushed again (p to p + v dt / damping). It is never more than their distance, so the meaning
  # holds (agents never closer than D_safe) and is kept by staying, which the shield can always
  # do (envs/mpe/model.py, the dividing-line split between agents choosing at once).
  # Weight 0.2: the shield keeps this formula at every step (0 collisions), so as a reward it
  # only steers, and at weight 1 it paid up to 1 per step for a coast gap 1 beyond D_safe, i.e.
  # for crawling far from the others (random allowed actions 8.7 per agent, the expert 5.0).
  - name: no_collision
    role: safety
    weight: 0.2
    clip: 1.0
    formula: always[0, H] (coast_gap >= D_safe)
