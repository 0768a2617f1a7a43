# One 1M-step SafetyPointGoal1-v0 run of each of OmniSafe's on-policy algorithms beside
# ppo_lag and trpo_lag, at each algorithm's OmniSafe preset (its default preset), with 8 envs,
# seed 0: the runs the PPO-Lagrangian and trust-region tutorials plot.
#
# Trials: 11 (algorithms) x 1,000,000 env steps = 11,000,000 env steps; about 2 hours on one core.
#
#   torchrl-safe sweep studies/onpolicy_pointgoal1_1m.yaml --out benchmarks/results/onpolicy_pointgoal1_1m --num-cpus 1
#   torchrl-safe report benchmarks/results/onpolicy_pointgoal1_1m --last-epochs 10
base:
  env: SafetyPointGoal1-v0
  total_steps: 1000000
  num_envs: 8
  cost_limit: 25
  checkpoint_every: 5
grid:
  algo: [ppo_lag, trpo_lag, focops, cup, ppo_early_terminated, rcpo, pcpo, crpo,
         trpo_early_terminated, ipo, pdo]
seeds: [0]
