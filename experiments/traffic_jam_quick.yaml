# The quick reproduction: Traffic-jam's four methods, two seeds, a small budget (a smoke test of
# the whole pipeline, not a learning claim: 20,000 env steps is well before the jump to arrivals that
# the full budget shows).
name: traffic_jam_quick
scenario: traffic_jam
methods: [stl_guided, mappo, maa2c, mappo_noshield]
seeds: [0, 1]
env_steps: 20000
eval_episodes: 5
