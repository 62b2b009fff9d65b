# The paper's MPE rows for simple_spread2 on what 2 cores allow: STL-guided MARL on MADDPG (stl_maddpg)
# against MADDPG on the paper's hand reward (maddpg), both shielded, three seeds, 300,000 env steps
# (12,000 episodes of 25 steps, 40% of the paper's 30,000; about 6-8 minutes per training on 2 cores),
# 50 held-out evaluation episodes. The full budget, with the MAPPO pair beside: simple_spread2.yaml.
name: simple_spread2_maddpg
scenario: simple_spread2
methods: [stl_maddpg, maddpg]
seeds: [0, 1, 2]
env_steps: 300000
eval_episodes: 50
