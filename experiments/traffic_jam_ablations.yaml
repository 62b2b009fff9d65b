# Why the STL reward learns about ten times slower than the hand reward on Traffic-jam with the
# shield (issue 40): the paper's method and the hand reward beside named variants of the STL
# reward, each changing one thing (the last: two of them together), 3 seeds each at the 300,000-step
# budget. The paper's method stays stl_guided exactly as the paper writes it; each variant is
# reported as a method of its own.
# Not tried: RLlib's reward or value normalization (RLlib 2.61's PPO on the new API stack has
# neither: no reward-normalizing connector, no PopArt), so the scale is varied by the spec instead.
name: traffic_jam_ablations
scenario: traffic_jam
methods: [stl_guided, mappo]
seeds: [0, 1, 2]
env_steps: 300000
eval_episodes: 20
variants:
  # phi_i2 paid as the change of its term (potential-based shaping of its value at the end)
  stl_reach_progress: {method: stl_guided, spec: specs/traffic_jam_reach_progress.yaml}
  # without phi_i3 (stop near the narrow road), which rewards waiting there
  stl_no_stop: {method: stl_guided, spec: specs/traffic_jam_no_stop.yaml}
  # bias 0: a step no longer costs about -2.05, so arriving early stops paying off
  stl_bias0: {method: stl_guided, spec: specs/traffic_jam_bias0.yaml}
  # every weight and the bias a tenth: returns of -10 to -30 for the critic instead of -100 to -300
  stl_scaled_tenth: {method: stl_guided, spec: specs/traffic_jam_scaled_tenth.yaml}
  # the critic's loss weighted a tenth as much (PPO's vf_loss_coeff 0.05 instead of 0.5)
  stl_low_vf_coeff: {method: stl_guided, ppo: {vf_loss_coeff: 0.05}}
  # two changes together, the two that each made it about three times faster: without phi_i3, a tenth
  stl_tenth_no_stop: {method: stl_guided, spec: specs/traffic_jam_tenth_no_stop.yaml}
