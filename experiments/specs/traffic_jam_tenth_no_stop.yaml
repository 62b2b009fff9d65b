# A variant of envs/specs/traffic_jam.yaml for experiments/traffic_jam_ablations.yaml: the two changes that each made the
# STL reward about three times faster, together: without stop_before_narrow_road (phi_i3), every weight and the bias a tenth.
# Everything else is the shipped spec's, comments included (tests/jobs/test_ablations.py checks it).
# STL specification of Traffic-jam and Traffic-jam Expansion (paper, "Case Study", eq. phi_i1..i4).
# One trace per agent: signals are per-agent arrays [n_agents, steps]; envs.traffic_jam computes
# them from its scene snapshot (stl_signals), the shield evaluates the same ones on predictions.
# Time is in env steps. Weights, clips and constants are ours: the paper does not print them.
name: traffic_jam
description: >
  Autonomous vehicles pass broken-down vehicles through the one open lane, keep a safe distance
  from the leading vehicles in their own and neighbouring lanes, reach their destinations, stop
  before the narrow road and are not blocked there for T_max steps or more.
window: 25          # L: the reward reads the last 25 steps
# b: minus the most the weighted, clipped terms can add up to (1 + 0.5 + 0.5 + 0.01 * eps_2 = 2.05),
# so no step pays more than 0 and only arriving (the agent leaves the road) ends the cost. With
# b = 0 an agent far from the narrow road earns about +0.5 per step and learns never to arrive.
# The weights keep a step's reward within [-4, 0] (returns of -100 to -300), a scale PPO's critic fits.
bias: -0.205
shield:
  gamma: 0.5        # CBF condition h(x') - h(x) >= -gamma h(x) (stlmarl.shield)
  cut_in_margin: 5.0  # a lane change may leave a barrier at min(CBF bound, 5 m) (stlmarl.shield)
constants:
  H: 24             # the paper's T - 1 over a 25-step window
  eps_1: 1.0        # safe margin [m] (phi_i1)
  a_brake: 5.0      # the ego's braking limit a_il [m/s^2]
  eps_2: 5.0        # arrival radius [m] (phi_i2)
  D_turn: 6.0       # room a car keeps to a broken-down car ahead in its target lane, to turn out [m]
  L_road: 15.0      # "near the narrow road": distance to p_road below this [m] (phi_i3, phi_i4)
  tau: 10           # steps within which a vehicle near the narrow road must stop (phi_i3)
  v_stop: 0.0       # "stopped": speed at or below this [m/s] (the paper: v <= 0)
  T_max: 20         # the longest allowed wait before the narrow road [steps] (phi_i4)
signals:
  speed: the ego's speed [m/s]
  dist_front: distance between the bounding boxes of the ego and the nearest vehicle ahead in its lane [m], +inf if none (lanes count from a lane change's command on; envs.traffic_jam.scene.leaders)
  speed_front: that vehicle's speed [m/s] (any finite value if none)
  dist_left_front: the same for the nearest vehicle ahead in the lane to the left [m], +inf if none or no lane (broken-down vehicles never move over, so they count in the ego's own lane only)
  speed_left_front: its speed [m/s]
  dist_right_front: the same in the lane to the right [m], +inf if none or no lane
  speed_right_front: its speed [m/s]
  dist_blocked: gap along the road from the ego's front to the rear of the nearest broken-down vehicle ahead in the ego's target lane [m], +inf if none (envs.traffic_jam.scene.blocked_gap)
  dist_dest: distance from the ego to its destination p_i,dest [m]
  dist_road: distance from the ego to the narrow-road point p_road [m]
  wait: steps the ego has been blocked (stopped) in front of the narrow road, t_wait [steps]
formulas:
  # phi_i1: a safe distance to the leading vehicle in the ego's and the neighbouring lanes.
  # The paper writes d - (v_j - v_i)^2 / (2 a_il) >= eps_1. We use the difference of the two
  # braking distances, d - max(v_i^2 - v_j^2, 0) / (2 a_brake): the gap the ego needs to stop
  # behind where its leader stops when both brake as hard as they can. That form is invariant
  # when both brake in one lane, so the shield (which assumes every other vehicle may brake at
  # once) can keep it there; a lane change under way is not over in one step, so the shield also
  # looks ahead along everyone braking (stlmarl/shield/backup.py). The paper's form is not
  # invariant when the leader brakes too (the paper's own CBF adds a (1 + eps) v headway for that). Both vanish for equal speeds and penalise closing in. One
  # conjunct per lane; each becomes a barrier h - eps_1 of the shield.
  - name: safe_distance
    role: safety
    weight: 0.01
    clip: 10.0
    formula: >
      always[0, H] (
        (dist_front - max(speed ** 2 - speed_front ** 2, 0) / (2 * a_brake) >= eps_1)
        and (dist_left_front - max(speed ** 2 - speed_left_front ** 2, 0) / (2 * a_brake) >= eps_1)
        and (dist_right_front - max(speed ** 2 - speed_right_front ** 2, 0) / (2 * a_brake) >= eps_1)
      )
  # Room to turn out (ours, not the paper's; weight 0: it does not enter the reward, only the
  # shield). A car that stops within a metre of a broken-down car can never steer around it (no
  # lateral motion without forward motion, no reversing): the shield would then hold it there for
  # the rest of the episode. So a car whose target lane is blocked ahead keeps D_turn of room to
  # the broken-down car, and brakes in time to keep it; committing to leave that lane lifts it.
  - name: turn_room
    role: safety
    weight: 0
    clip: 10.0
    formula: always[0, H] (dist_blocked - speed ** 2 / (2 * a_brake) >= D_turn)
  # phi_i2: eventually reach the destination.
  - name: reach_destination
    role: task
    weight: 0.001
    formula: eventually[0, H] (dist_dest <= eps_2)
  # phi_i4: near the narrow road, the wait stays below T_max.
  - name: bounded_wait
    role: task
    weight: 0.01
    clip: 5.0
    formula: always[0, H] (not (dist_road <= L_road) or (wait < T_max))
