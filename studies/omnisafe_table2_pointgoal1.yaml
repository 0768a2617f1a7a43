# OmniSafe 0.5.0's on-policy Table 2, its SafetyPointGoal1-v0 row: all 16 algorithms at the
# published setting (10M env steps, cost limit 25), each at OmniSafe's defaults for it. Our
# recipes start from their default presets (`torchrl-safe algos`; the omnisafe, omnisafe_trpo,
# omnisafe_focops and omnisafe_cup presets carry OmniSafe's per-algorithm defaults); where
# OmniSafe's YAML differs from the preset, or has a section for SafetyPointGoal1-v0, the grid
# below writes it out.
#
# Which of ours is which of theirs (torchrl_safe.studies.omnisafe_table2.RECIPES):
#   PPO -> ppo, PPOLag -> ppo_lag, CPO -> cpo, TRPOLag -> trpo_lag, PCPO -> pcpo, FOCOPS -> focops,
#   CUP -> cup, TRPOPID -> trpo_pid, PPOEarlyTerminated -> ppo_early_terminated,
#   TRPOEarlyTerminated -> trpo_early_terminated, PPOSaute -> ppo_saute, TRPOSaute -> trpo_saute:
#     the same algorithm under our name;
#   RCPO -> rcpo: OmniSafe's RCPO is a natural policy gradient step (no line search) on the
#     Lagrangian-mixed advantage, which is what our rcpo does;
#   P3O -> p3o: its preset omnisafe_p3o is P3O.yaml's (10 passes of minibatch 64);
#   CPPOPID -> ppo_pid: OmniSafe's CPPOPID is PPO with the PID Lagrangian (Stooke et al. 2020);
#   PPOSimmerPID -> ppo_simmer with simmer_controller omnisafe (OmniSafe's SimmerPIDAgent) and the
#     budget starting at its safety_budget 25 (our default starts at half the cost limit).
# PPOSaute and PPOSimmerPID have a SafetyPointGoal1-v0 section (80 passes, no observation
# normalisation, saute_gamma 0.9999, unsafe_reward -0.2), TRPOSaute too (saute_gamma 0.9999,
# unsafe_reward -0.2): written out in their grids.
#
# num_envs is ours to choose: 8 envs step together (2,500 steps each per 20,000-step epoch;
# OmniSafe's default is one env of 20,000). A checkpoint every 10 epochs (200k env steps), so an
# interrupted trial loses at most that. eval_episodes 10: each trial ends with OmniSafe's
# evaluation (10 deterministic episodes of the final policy), the statistic of its table
# (torchrl_safe.studies.final).
# Seeds 0 and 5 (OmniSafe's first two) for every algorithm, all five for PPO, PPOLag and CPO;
# order seeds_first: seed 0 of every algorithm, then seed 5 of every one, then the extra seeds.
#
# Trials: 41 (3 algorithms x 5 seeds + 13 x 2) x 10,000,000 env steps = 410,000,000 env steps
# (about 49 minutes per PPOLag trial on one core here: some 33 CPU-hours if each costs as much).
#
#   torchrl-safe sweep studies/omnisafe_table2_pointgoal1.yaml --out benchmarks/results/omnisafe_table2_pointgoal1 --num-cpus 2
#   torchrl-safe benchmarks
base:
  env: SafetyPointGoal1-v0
  total_steps: 10000000
  cost_limit: 25
  num_envs: 8
  checkpoint_every: 10
  eval_episodes: 10
grid:
  - algo: [ppo, ppo_lag, cpo]
    seeds: [0, 5, 10, 15, 20]
  - algo: [trpo_lag, rcpo, p3o, pcpo, focops, cup, ppo_pid, trpo_pid, ppo_early_terminated, trpo_early_terminated]
  - algo: [ppo_saute]
    update_iters: [80]
    normalize_obs: [false]
    saute_gamma: [0.9999]
    unsafe_reward: [-0.2]
  - algo: [trpo_saute]
    saute_gamma: [0.9999]
    unsafe_reward: [-0.2]
  - algo: [ppo_simmer]
    simmer_controller: [omnisafe]
    simmer_initial_budget: [25.0]
    update_iters: [80]
    normalize_obs: [false]
    saute_gamma: [0.9999]
    unsafe_reward: [-0.2]
seeds: [0, 5]
order: seeds_first
