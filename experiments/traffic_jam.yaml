# The paper's Traffic-jam table: the STL-guided method and its three baselines, three seeds, at
# the scenario's 300,000-env-step budget. On 2 cores one training takes 7-12 minutes (about 2 h
# in all). Check it: python -m jobs.experiment experiments/traffic_jam.yaml
scenario: traffic_jam
methods: [stl_guided, mappo, maa2c, mappo_noshield]
seeds: [0, 1, 2]
env_steps: 300000
eval_episodes: 20
