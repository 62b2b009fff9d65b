# The paper's MPE rows for simple_coordination2: STL-guided MARL on MADDPG (stl_maddpg) against MADDPG on the
# paper's hand reward (maddpg), both shielded; then ours on MAPPO, the same two rewards
# (stl_guided, mappo). Three seeds, the paper's 30,000 episodes of 25 steps (750,000 env steps;
# 15-25 minutes per training on 2 cores), 50 held-out evaluation episodes.
scenario: simple_coordination2
methods: [stl_maddpg, maddpg, stl_guided, mappo]
seeds: [0, 1, 2]
env_steps: 750000
eval_episodes: 50
