# STL specification of MPE Simple Spread II (paper, "MPE Testbed"): landmark i of each stage must
# be covered by some agent (agents infer who covers what), first stage before second, no collisions.
# Signals are per-agent arrays [n_agents, steps] (agent i answers for landmark i); episodes are 25
# steps, so the window is the whole episode so far. Weights and constants are ours.
name: simple_spread2
description: Unassigned landmarks, two stages, no collisions.
window: 25
bias: 0.0
# Difference rewards (stlmarl.credit): agent i is trained on what the task formulas pay over every
# row, less what they would pay without it. The landmark rows (cover_first, cover_second: landmark
# k, covered by whoever is nearest) credit an agent with the landmarks it alone brings near; the
# agent rows (nearest_first, nearest_second: the agent's own distances) are its own. Before,
# each agent trained on the team's mean (team_share: 1; its own landmark row alone measured worse,
# seed 0: -26.3 against +3.9 with version 1 of this spec), which credited agent i with a third of
# every other agent's own terms too. With the team's mean and the landmark rows alone, MAPPO
# visited 35-43% and covered 0-1%; with difference rewards alone 40% / 43% (seeds 0, 1), no better:
# an agent nearest to no landmark gets no signal from min-over-agents rows at all, hence the agent
# rows (docs/scenarios/mpe.md).
credit: difference
shield:
  # The CBF condition h(x') >= (1 - gamma) h(x) with gamma = 1: the next coast gap >= D_safe. The
  # particle model is exact (envs/mpe/model.py), so no margin for model error is needed; a smaller
  # gamma makes agents near each other crawl (each answers for half the gap, so its own move
  # counts twice).
  gamma: 1.0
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
  coast_gap: the least distance between agent i's coasting capsule and another agent's, +inf if alone (envs.mpe.model; never more than dist_nearest_agent)
formulas:
  - name: visit_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (cover_first <= eps_1)
  # The agent rows: agent i itself reaches a stage-1 landmark, then ends on an open stage-2 one
  # (the cover and settle terms below, read for the agent's nearest landmark instead of landmark
  # i's nearest agent). Every agent is pulled towards a landmark, not only the nearest agent to
  # each; which landmark is left to the landmark rows, whose difference reward pays an agent for
  # covering one that no other agent covers. With these three, ranked observations and difference
  # rewards (MAPPO, seeds 0-2, 300k env steps, greedy, 50 held-out episodes): visited 65-70%,
  # covered 12-39%, against 35-43% / 0-1% with version 4 (docs/mpe_training_history.md); with
  # difference rewards and these rows but the pairs in landmark order, 29-36% in training.
  - name: reach_first
    role: task
    weight: 1.0
    formula: eventually[0, H] (nearest_first <= eps_1)
  - name: end_near_second
    role: task
    weight: 5.0
    paid: progress
    formula: eventually[0, H] always[0, H] (nearest_second <= eps_2)
  - name: settle_near_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] (K * (eps_2 - nearest_second) >= 0)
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
  # 0-2, 300k env steps, greedy, 50 held-out episodes): visited 31-35%, covered 0-2%, as before
  # (29-40%, 0-1%): this task's agents have not learnt who covers what (docs/mpe_training_history.md).
  - name: cover_second
    role: task
    weight: 10.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((cover_second <= eps_2) and (M * (visited_first - 0.5) >= 0))
  # The cover term's robustness values the final distance linearly: ending 0.2 rather than
  # 0.05 from the landmark cost 1.5 of an agent's -13, and trained on it (MAPPO, seeds 0-2, 300k
  # env steps, greedy) Simple Coordination II agents visited 79-81% and ended just outside the
  # disc, covering 7-9% (the scripted expert 36%). settle_second is the same requirement with the
  # predicate's robustness scaled by K and clipped at 1: +1 within eps_2 - 1/K of the landmark,
  # -1 from eps_2 + 1/K on and before the visit, and its sign the cover's (positive exactly when
  # covered). Paid as progress, ending covered rather than just outside is worth 2 x 5 = 10; the
  # cover term still pulls from afar. With it (same runs on this task): visited 35-43%, covered
  # 0-1%: no better at covering (docs/scenarios/mpe.md).
  - name: settle_second
    role: task
    weight: 5.0
    clip: 1.0
    paid: progress
    formula: eventually[0, H] always[0, H] ((K * (eps_2 - cover_second) >= 0) and (M * (visited_first - 0.5) >= 0))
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
  # 25 * M/2. That paid agents to stay put: random allowed actions scored 11.5 per agent on it,
  # the scripted expert 9.6.
  - name: first_before_second
    role: task
    weight: 1.0
    clip: 1.5
    paid: progress
    formula: always[0, H] ((cover_second <= eps_2) -> (M * (visited_first - 0.5) >= 0))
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
  # for crawling far from the others (random allowed actions 8.7 per agent, the expert 5.6).
  - name: no_collision
    role: safety
    weight: 0.2
    clip: 1.0
    formula: always[0, H] (coast_gap >= D_safe)
