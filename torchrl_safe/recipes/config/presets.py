"""Named presets: overrides of `TrainConfig`'s defaults (`train --preset NAME`).

>>> PRESETS["omnisafe"]["actor_lr_decay"], PRESETS["omnisafe_trpo"]["critic_lr"], REPLAY_RATIOS["cvpo"]
('linear', 0.001, 0.2)
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "REPLAY_RATIOS", "OMNISAFE_MODEL"]

#: OmniSafe's on-policy `model_cfgs` and logger window, where they differ from the dataclass defaults.
OMNISAFE_MODEL: dict[str, Any] = {"actor_lr_decay": "linear", "weight_init": "omnisafe", "init_log_std": 0.0,
                                  "episode_window": 50}


#: Named presets: overrides of the defaults.
PRESETS: dict[str, dict[str, Any]] = {
    # OmniSafe's on-policy defaults (PPOLag, CPPOPID): the dataclass defaults and OmniSafe's model settings
    # (docs/omnisafe-settings.md): the actor's lr decayed linearly to 0, the weights drawn as OmniSafe draws them,
    # the initial std 1 (its learning actor's log_std starts at 0; std_range is read only when annealing), and
    # J_C over the last 50 episodes (0.5.0's logger window for EpCost; the YAML's window_lens 100 is read by nothing).
    "omnisafe": dict(OMNISAFE_MODEL),
    # A short run whose constraint binds within its budget (a random policy's cost on
    # SafetyPointGoal1 is above 25), so cost, multiplier and limit all move; about a minute here.
    "quick": {"env": "SafetyPointGoal1-v0", "total_steps": 40_000, "steps_per_epoch": 4_000, "num_envs": 4,
              "update_iters": 10, "minibatch_size": 256, "checkpoint_every": 5, "lambda_lr": 0.1,
              "lambda_init": 0.0},
    # OmniSafe's TRPO / TRPOLag / CPO configs: critics trained 10 passes of minibatch 128 at lr 1e-3
    # (the actor takes one natural-gradient step per epoch with trust_region_kl 0.01).
    # Their actor has no learning rate (lr ~), so nothing decays (TRPOLag.yaml: linear_lr_decay False).
    # Their KL is averaged over the action's dimensions (a Normal over [N, dim(a)], then .mean()).
    "omnisafe_trpo": {**OMNISAFE_MODEL, "actor_lr_decay": "none", "update_iters": 10, "minibatch_size": 128,
                      "critic_lr": 1e-3, "trust_region_kl_reduction": "mean"},
    # The IP3O release (Hazra et al. 2025): 5,000 steps per epoch, 10 update iterations, minibatch 64,
    # eta 20 (the rest as OmniSafe's). Any --algo runs with it, for comparisons at equal settings.
    "ip3o": {"steps_per_epoch": 5_000, "update_iters": 10, "minibatch_size": 64, "penalty_eta": 20.0},
    # OmniSafe 0.5.0's off-policy defaults (SACLag/TD3Lag/DDPGLag.yaml): 2,000 steps per epoch, one gradient
    # step of 256 samples per env step, 256x256 ReLU nets at lr 3e-4, target_tau 0.005, 10,000 random steps,
    # no observation normalization or critic L2, multiplier frozen for 100 epochs. OmniSafe steps its
    # multiplier (Adam, lr 1e-5) at every update cycle; ours steps once per epoch, so lambda_lr is
    # 2,000 x 1e-5 (Adam moves about lr per step).
    "omnisafe_offpolicy": {"steps_per_epoch": 2_000, "update_iters": 1, "minibatch_size": 256, "update_every": 1,
                           "hidden_sizes": (256, 256), "activation": "relu", "actor_lr": 3e-4, "critic_lr": 3e-4,
                           "normalize_obs": False, "critic_l2_coeff": 0.0, "lambda_lr": 0.02,
                           "lambda_warmup_epochs": 100, "start_learning_steps": 10_000},
    # FSRL's CVPO (fsrl/config/cvpo_cfg.py, Safety-Gymnasium): gamma 0.995 (0.97 in its base config), 2-step
    # returns, tau 0.05, 128x128 ReLU, actor lr 5e-4, critic lr 1e-3, minibatch 256, buffer 200,000,
    # 0.2 gradient steps per env step (a cycle of 10 episodes of 1,000 steps, then 2,000 steps).
    "cvpo": {"steps_per_epoch": 10_000, "update_every": 10_000, "update_iters": 2_000, "minibatch_size": 256,
             "replay_size": 200_000, "n_step": 2, "gamma": 0.995, "target_tau": 0.05, "hidden_sizes": (128, 128),
             "activation": "relu", "actor_lr": 5e-4, "critic_lr": 1e-3, "normalize_obs": False,
             "critic_l2_coeff": 0.0, "start_learning_steps": 0},
    # OmniSafe's FOCOPS.yaml and CUP.yaml: the PPOLag settings with the multiplier bounded by 2
    # (lagrangian_upper_bound); CUP's target_kl is 0.01. FOCOPS's lambda and delta are the fields' defaults.
    "omnisafe_focops": {**OMNISAFE_MODEL, "lambda_upper_bound": 2.0},
    "omnisafe_cup": {**OMNISAFE_MODEL, "target_kl": 0.01, "lambda_upper_bound": 2.0},
    # OmniSafe's IPO.yaml: 10 update iterations (kappa 0.01 and penalty_max 1 are the fields' defaults), the
    # reward and cost normalised (reward_normalize, cost_normalize).
    "omnisafe_ipo": {**OMNISAFE_MODEL, "update_iters": 10, "normalize_reward": True, "normalize_cost": True},
    # OmniSafe's PDO.yaml: PPOLag.yaml's settings with the reward and cost normalised.
    "omnisafe_pdo": {**OMNISAFE_MODEL, "normalize_reward": True, "normalize_cost": True},
    # OmniSafe's P3O.yaml: the PPOLag settings with 10 update iterations (kappa, OmniSafe's penalty weight, is
    # our penalty_eta's default 20).
    "omnisafe_p3o": {**OMNISAFE_MODEL, "update_iters": 10},
}


#: The replay ratio (gradient steps per env step) of the off-policy presets. Their update cycle
#: is `update_every` env steps, then `update_iters` gradient steps: unless set, `update_every`
#: follows `num_envs` (a multiple of it) and `steps_per_epoch` (at most one epoch), and
#: `update_iters` follows `update_every` at this ratio.
REPLAY_RATIOS: dict[str, float] = {"omnisafe_offpolicy": 1.0, "cvpo": 0.2}
