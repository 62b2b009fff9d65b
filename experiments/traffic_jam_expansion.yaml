# The paper's Traffic-jam Expansion table (6 agents): the STL-guided method and its three
# baselines, three seeds, the scenario's 600,000-env-step budget (about 1 h per training on
# 2 cores, 12 h in all).
scenario: traffic_jam_expansion
methods: [stl_guided, mappo, maa2c, mappo_noshield]
seeds: [0, 1, 2]
env_steps: 600000
eval_episodes: 20
