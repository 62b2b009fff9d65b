# The paper's MPE row for simple_spread2: STL-guided MAPPO against MAPPO on the paper's hand reward (the
# paper's baseline is MADDPG), three seeds, its 30,000 episodes of 25 steps (750,000 env steps;
# 15-20 minutes per training on 2 cores), 50 held-out evaluation episodes.
scenario: simple_spread2
methods: [stl_guided, mappo]
seeds: [0, 1, 2]
env_steps: 750000
eval_episodes: 50
