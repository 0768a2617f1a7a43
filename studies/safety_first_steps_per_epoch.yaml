# The central finding of "Safety First: The Effects of Hyperparameter Tuning in Safe
# Reinforcement Learning": the steps per epoch matter most. On SafetyCarGoal2-v0 at cost limit
# 100, PPOLag and TRPOLag with 20,000 steps per epoch reach far higher returns than with 1,024, at
# no extra cost, and TRPOLag then beats PPOLag. Both algorithms at both epoch lengths, OmniSafe's
# defaults otherwise (the default presets of ppo_lag and trpo_lag), 5,120,000 env steps each
# (5,000 epochs of 1,024 or 256 of 20,000), 8 envs stepping together (ours to choose), a
# checkpoint every 10 epochs, seeds 0 and 1, one seed of every setting before the second of any.
#
# Trials: 8 (2 algorithms x 2 epoch lengths x 2 seeds) x 5,120,000 env steps = 40,960,000 env steps
# (about 8 minutes per 1M steps of ppo_lag on one core here: some 5.5 CPU-hours).
#
#   torchrl-safe sweep studies/safety_first_steps_per_epoch.yaml --out benchmarks/results/safety_first_steps_per_epoch --num-cpus 2
#   torchrl-safe benchmarks
base:
  env: SafetyCarGoal2-v0
  cost_limit: 100
  total_steps: 5120000
  num_envs: 8
  checkpoint_every: 10
grid:
  algo: [ppo_lag, trpo_lag]
  steps_per_epoch: [1024, 20000]
seeds: [0, 1]
order: seeds_first
