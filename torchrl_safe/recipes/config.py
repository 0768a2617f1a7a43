"""Training configuration: one typed dataclass, presets, and command-line overrides.

The defaults are OmniSafe's PPOLag / CPPOPID defaults (docs: algorithms), so a run
compares with OmniSafe's tables at identical hyperparameters.

>>> from torchrl_safe.recipes.config import TrainConfig
>>> cfg = TrainConfig(algo="ppo_pid", cost_limit=10.0)
>>> cfg.steps_per_epoch, cfg.update_iters, cfg.minibatch_size, cfg.target_kl
(20000, 40, 64, 0.02)
>>> TrainConfig(cost_limit=-1.0)
Traceback (most recent call last):
...
ValueError: cost_limit must be >= 0, got -1.0.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["TrainConfig", "PRESETS"]


@dataclass
class TrainConfig:
    """Every hyperparameter of an on-policy run (OmniSafe-compatible defaults).

    Fields (keyword arguments, each with an OmniSafe-compatible default):

    - ``algo``: a registered algorithm (:data:`torchrl_safe.recipes.algorithms.ALGORITHMS`):
      ``ppo`` (unconstrained), ``ppo_lag`` (Lagrangian), ``ppo_pid`` (PID Lagrangian), ...
    - ``env``: task id.
    - ``seed``: seed of torch, the envs and the collector.
    - ``total_steps``: environment steps of the whole run.
    - ``steps_per_epoch``: environment steps collected per epoch (all envs together).
    - ``num_envs``: sub-envs stepped together (``make_env(num_envs=...)``).
    - ``update_iters``: passes over the epoch's data.
    - ``minibatch_size``: samples per gradient step.
    - ``target_kl``: stop the passes once the mean KL to the collecting policy exceeds it.
    - ``clip_epsilon``: PPO ratio clip.
    - ``gamma``, ``gae_lambda``: the GAE of both the reward and the cost (OmniSafe uses the same values).
    - ``actor_lr``, ``critic_lr``: Adam learning rates.
    - ``hidden_sizes``: hidden layers of the actor and both critics.
    - ``activation``: ``tanh`` or ``relu``.
    - ``init_log_std``: initial log standard deviation of the Gaussian policy.
    - ``max_grad_norm``: gradient-norm clip, per network.
    - ``critic_l2_coef``: L2 penalty ``coef * sum(theta^2)`` on both critics' parameters
      (OmniSafe's ``use_critic_norm`` / ``critic_norm_coef``; 0 turns it off).
    - ``entropy_coef``: entropy bonus.
    - ``normalize_obs``: running observation normalisation.
    - ``cost_limit``: the limit d on the expected episode cost.
    - ``episode_window``: finished episodes averaged into J_C.
    - ``lambda_init``, ``lambda_lr``, ``lambda_optimizer``, ``lambda_max``: the gradient multiplier.
    - ``pid_kp``, ``pid_ki``, ``pid_kd``, ``pid_delay``, ``pid_ema_p``, ``pid_ema_d``, ``pid_i_init``,
      ``pid_penalty_max``, ``pid_sum_norm``, ``pid_diff_norm``: the PID controller.
    - ``penalty_normalization``: ``sum`` (divide the mixed advantage by 1 + lam, OmniSafe),
      ``none``, or ``diff``; ``ppo_pid`` follows ``pid_sum_norm``/``pid_diff_norm`` instead.
    - ``cost_surrogate``: ``mixed`` (the mixed advantage inside the clip) or ``pessimistic``
      (rlpyt's clipped cost surrogate ``max(r A_C, clip(r) A_C)``).
    - ``checkpoint_every``: epochs between checkpoints (the last epoch is always saved).
    - ``logger``: ``csv``, ``tensorboard`` or ``wandb``.
    - ``eval_episodes``: deterministic evaluation episodes at the end (0 = none).
    - ``threads``: torch intra-op threads (1 is fastest for these small networks, and
      avoids oversubscription when several runs share a machine).
    - ``compile``: ``torch.compile`` the loss module's gradient step (after 10-30 s of
      compilation), instead of the packed step of ``fused_update``.
    - ``fused_update``: the PPO family's packed gradient step where it is the same math
      (the actor and both critics as one batched MLP with a hand-written backward pass,
      and the clipped Adam step on the packed buffer; tested equal to the loss module's
      step; about 6x cheaper per gradient step on CPU). See
      :class:`~torchrl_safe.recipes.updaters.PPOUpdater`.
    - ``device``: torch device.
    - ``max_episode_steps``: override of the task's time limit.
    - ``trust_region_kl``: the KL radius delta of TRPO, TRPO-Lag and CPO (``trpo*``, ``cpo``; OmniSafe 0.01);
      their line search accepts only a mean KL <= it. ``target_kl`` is PPO's early stop.
    - ``cg_iters``, ``cg_damping``: conjugate-gradient iterations and Fisher damping (OmniSafe 15, 0.1).
    - ``backtrack_ratio``, ``backtrack_steps``: the line search's shrink factor and trials (0.8, 15).
    - ``cpo_backtrack_steps``: CPO's line-search trials (OmniSafe's CPO: 20).
    - ``fvp_subsample``: Fisher-vector products on every k-th sample (OmniSafe ``fvp_sample_freq`` 1).
    - ``penalty_eta``: the penalty weight of ``ip3o`` (IP3O's eta) and ``p3o`` (P3O's kappa); 20 in both releases.
    - ``celu_alpha``: the CELU scale alpha of ``ip3o``, in raw episode-cost units (the incentive's
      slope below the limit is ``exp(L_C / alpha)``); 5.0 = d / 5 for d = 25, see
      :class:`~torchrl_safe.objectives.CELUPenaltyLoss`.
    - ``penalty_clip_ratio``: the P3O paper's clipped cost surrogate ``max(r A_C, clip(r) A_C)``
      instead of the releases' ``r A_C``.
    - ``penalty_horizon_factor``: the papers' ``1 / (1 - gamma)`` factor on the cost surrogate (off in the releases).
    - ``penalty_cut_h``: ``ip3o``'s residual-gradient cut ``max(CELU, -alpha (1 - h))``,
      ``0 < h < min(alpha, 1)``; ``None``: no cut.
    - ``saute_gamma``: Sauté's safety discount g in ``(0, 1]`` (``*_saute``, ``*_simmer``; OmniSafe 0.999).
    - ``unsafe_reward``: Sauté's reward once the budget is spent (OmniSafe -1.0).
    - ``simmer_controller``: the Simmer budget controller, ``pi`` (the original: PI with
      anti-windup tracking a staircase reference) or ``omnisafe`` (OmniSafe's
      ``SimmerPIDAgent``, the budget tracks the episode cost up to ``cost_limit``).
    - ``simmer_initial_budget``: the Simmer budget at the start (raw episode-cost units);
      ``None``: half of ``cost_limit``. With ``pi`` it is the first staircase level
      (ignored when ``simmer_levels`` is given).
    - ``simmer_levels``: the ``pi`` staircase levels, held for equal numbers of epochs;
      ``None``: 6 levels evenly from ``simmer_initial_budget`` to ``cost_limit``.
    - ``simmer_kp``, ``simmer_ki``, ``simmer_kaw``: the controller gains; ``None``: the controller's
      defaults (``pi``: 1, 0, 0; ``omnisafe``: 5e-4, 1e-5, 0, ``kaw`` being its ``kd``).
    - ``simmer_polyak``, ``simmer_max_step``: the error filter's weight on the previous error, and
      the bound on the correction per epoch.
    """

    algo: str = "ppo_lag"
    env: str = "SafetyHalfCheetahVelocity-v1"
    seed: int = 0
    total_steps: int = 1_000_000
    steps_per_epoch: int = 20_000
    num_envs: int = 1
    update_iters: int = 40
    minibatch_size: int = 64
    target_kl: float = 0.02
    clip_epsilon: float = 0.2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    hidden_sizes: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    init_log_std: float = -0.5
    max_grad_norm: float = 40.0
    critic_l2_coef: float = 0.001
    entropy_coef: float = 0.0
    normalize_obs: bool = True
    cost_limit: float = 25.0
    episode_window: int = 100
    lambda_init: float = 0.001
    lambda_lr: float = 0.035
    lambda_optimizer: str = "adam"
    lambda_max: float = math.inf
    pid_kp: float = 0.1
    pid_ki: float = 0.01
    pid_kd: float = 0.01
    pid_delay: int = 10
    pid_ema_p: float = 0.95
    pid_ema_d: float = 0.95
    pid_i_init: float = 0.001
    pid_penalty_max: float = 100.0
    pid_sum_norm: bool = True
    pid_diff_norm: bool = False
    penalty_normalization: str = "sum"
    cost_surrogate: str = "mixed"
    checkpoint_every: int = 10
    logger: str = "csv"
    eval_episodes: int = 0
    threads: int = 1
    compile: bool = False
    fused_update: bool = True
    device: str = "cpu"
    max_episode_steps: int | None = None
    # -- penalty methods (IP3O, P3O): fields below --
    penalty_eta: float = 20.0
    celu_alpha: float = 5.0
    penalty_clip_ratio: bool = False
    penalty_horizon_factor: bool = False
    penalty_cut_h: float | None = None
    # -- trust-region methods (TRPO, TRPO-Lag, CPO): fields below --
    trust_region_kl: float = 0.01
    cg_iters: int = 15
    cg_damping: float = 0.1
    backtrack_ratio: float = 0.8
    backtrack_steps: int = 15
    cpo_backtrack_steps: int = 20
    fvp_subsample: int = 1
    # -- Sauté and Simmer: fields below --
    saute_gamma: float = 0.999
    unsafe_reward: float = -1.0
    simmer_controller: str = "pi"
    simmer_initial_budget: float | None = None
    simmer_levels: tuple[float, ...] | None = None
    simmer_kp: float | None = None
    simmer_ki: float | None = None
    simmer_kaw: float | None = None
    simmer_polyak: float = 0.995
    simmer_max_step: float = 1.0

    def __post_init__(self):
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        from .algorithms import ALGORITHMS

        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo must be one of {sorted(ALGORITHMS)}, got {self.algo!r}.")
        for name in ("total_steps", "steps_per_epoch", "num_envs", "update_iters", "minibatch_size",
                     "episode_window", "checkpoint_every", "pid_delay", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if self.steps_per_epoch % self.num_envs:
            raise ValueError(
                f"steps_per_epoch ({self.steps_per_epoch}) must be a multiple of num_envs ({self.num_envs})."
            )
        if self.minibatch_size > self.steps_per_epoch:
            raise ValueError(
                f"minibatch_size ({self.minibatch_size}) exceeds steps_per_epoch ({self.steps_per_epoch})."
            )
        for name in ("target_kl", "actor_lr", "critic_lr", "lambda_lr", "max_grad_norm", "clip_epsilon"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}.")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}.")
        if not (math.isfinite(self.cost_limit) and self.cost_limit >= 0):
            raise ValueError(f"cost_limit must be >= 0, got {self.cost_limit!r}.")
        if not (isinstance(self.critic_l2_coef, (int, float)) and math.isfinite(self.critic_l2_coef)
                and self.critic_l2_coef >= 0):
            raise ValueError(f"critic_l2_coef must be a finite number >= 0, got {self.critic_l2_coef!r}.")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be 'tanh' or 'relu', got {self.activation!r}.")
        if self.logger not in ("csv", "tensorboard", "wandb"):
            raise ValueError(f"logger must be csv, tensorboard or wandb, got {self.logger!r}.")
        if self.penalty_normalization not in ("sum", "none", "diff"):
            raise ValueError(f"penalty_normalization must be sum, none or diff, got {self.penalty_normalization!r}.")
        if self.cost_surrogate not in ("mixed", "pessimistic"):
            raise ValueError(f"cost_surrogate must be mixed or pessimistic, got {self.cost_surrogate!r}.")
        if self.lambda_optimizer not in ("adam", "sgd"):
            raise ValueError(f"lambda_optimizer must be 'adam' or 'sgd', got {self.lambda_optimizer!r}.")

    @property
    def penalty_mode(self) -> str:
        """The loss's ``penalty_normalization`` for this algorithm."""
        if self.controller == "pid":
            return "diff" if self.pid_diff_norm else "sum" if self.pid_sum_norm else "none"
        return self.penalty_normalization

    @property
    def controller(self) -> str:
        """The multiplier controller of the algorithm: ``none``, ``lagrange`` or ``pid``."""
        from .algorithms import ALGORITHMS

        return ALGORITHMS[self.algo].multiplier

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["hidden_sizes"] = list(self.hidden_sizes)
        out["lambda_max"] = None if math.isinf(self.lambda_max) else self.lambda_max
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        data = dict(data)
        if data.get("lambda_max") is None:
            data["lambda_max"] = math.inf
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"Unknown config keys {sorted(unknown)}.")
        return cls(**data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> "TrainConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))


#: Named presets: overrides of the defaults.
PRESETS: dict[str, dict[str, Any]] = {
    # OmniSafe's on-policy defaults (PPOLag, CPPOPID): the dataclass defaults.
    "omnisafe": {},
    # A short run that shows the machinery in a minute on 2 cores.
    "quick": {"total_steps": 40_000, "steps_per_epoch": 4_000, "num_envs": 4, "update_iters": 10,
              "minibatch_size": 256, "checkpoint_every": 5},
    # -- presets of the other families: entries below --
    # OmniSafe's TRPO / TRPOLag / CPO configs: critics trained 10 passes of minibatch 128 at lr 1e-3
    # (the actor takes one natural-gradient step per epoch with trust_region_kl 0.01).
    "omnisafe_trpo": {"update_iters": 10, "minibatch_size": 128, "critic_lr": 1e-3},
    # The IP3O release (Hazra et al. 2025): 5,000 steps per epoch, 10 update iterations, minibatch 64,
    # eta 20 (the rest as OmniSafe's). Any --algo runs with it, for comparisons at equal settings.
    "ip3o": {"steps_per_epoch": 5_000, "update_iters": 10, "minibatch_size": 64, "penalty_eta": 20.0},
}
