# The quick reproduction: Traffic-jam's four methods, two seeds, 170,000 env steps each: past the
# point where the STL-guided method starts to get its agents through the narrow road (about
# 140,000-155,000 env steps on seeds 0 and 1), short of the paper's 300,000. Its trainings run
# two at a time on 2 cores (jobs.experiment.CELL_LAYOUT) and repeat exactly from their seeds.
name: traffic_jam_quick
scenario: traffic_jam
methods: [stl_guided, mappo, maa2c, mappo_noshield]
seeds: [0, 1]
env_steps: 170000
eval_episodes: 5
