"""`TrainConfig`: every hyperparameter of a run, each field with its help right under it.

The help of a field is the string literal under it (an attribute docstring, read
here with `ast` once at import): `field_help()` gives it to `train --help` and to
the docs' field list (the API reference renders the same docstrings). A field that
sets an argument of a part of the run is named after it, prefixed by the part
(`MULTIPLIER_ARGS`: `lambda_upper_bound` is `LagrangeMultiplier(upper_bound=...)`,
`pid_integral_init` is `PIDLagrangeController(integral_init=...)`; `target_tau` is
the target nets' `tau`; `entropy_coeff` and `critic_l2_coeff` as in the losses).
A renamed field (`RENAMED`) still works under its old name, with a `FutureWarning`:
as a keyword, in `from_dict` (an old `config.json` or checkpoint), in overrides and
as an attribute. Every value is checked on construction (`checks`), so an error names the
field the user set. This module imports only the standard library.

>>> cfg = TrainConfig(algo="ppo_pid", cost_limit=10.0)
>>> cfg.steps_per_epoch, cfg.update_iters, cfg.minibatch_size, cfg.target_kl
(20000, 40, 64, 0.02)
>>> import warnings
>>> with warnings.catch_warnings(record=True) as caught:
...     warnings.simplefilter("always")
...     old = TrainConfig(lambda_max=5.0)
>>> old.lambda_upper_bound, str(caught[0].message)
(5.0, 'config field renamed: lambda_max is now lambda_upper_bound; the old name will go away.')
>>> field_help()["cost_limit"]
'The limit d on the expected episode cost (the one value every part reads).'
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .checks import check_type, check_values

__all__ = ["TrainConfig", "field_names", "field_help", "renamed_fields", "RENAMED", "FAST_PATHS_KEY"]

#: The fields renamed, `{old name: new name}`: the old names still work, with a `FutureWarning`.
RENAMED = {"lambda_max": "lambda_upper_bound", "pid_ema_p": "pid_ema_alpha_p", "pid_ema_d": "pid_ema_alpha_d",
           "pid_i_init": "pid_integral_init", "polyak": "target_tau"}

#: The key of `config.json` that records the fast paths a run takes (`RunParts.paths`).
FAST_PATHS_KEY = "fast_paths"


@dataclass
class TrainConfig:
    """Every hyperparameter of a run, with OmniSafe-compatible defaults.

    The defaults are OmniSafe's PPOLag / CPPOPID defaults, so a run compares with
    OmniSafe's tables at identical hyperparameters; the presets (`PRESETS`) change
    some of them. Each field is a keyword argument, documented below.
    """

    algo: str = "ppo_lag"
    """A registered algorithm (`torchrl-safe algos` lists them): `ppo` (unconstrained), `ppo_lag`
    (Lagrangian), `ppo_pid` (PID Lagrangian), ..."""
    env: str = "SafetyHalfCheetahVelocity-v1"
    """The task id (`torchrl-safe envs` lists them)."""
    seed: int = 0
    """The seed of torch, numpy, the envs and the collector, in [0, 2**32 - 1] (numpy's seeds)."""
    total_steps: int = 1_000_000
    """Environment steps of the whole run; a multiple of `steps_per_epoch` (`config_from` rounds a
    request up and says so)."""
    steps_per_epoch: int = 20_000
    """Environment steps collected per epoch (all envs together). Every epoch starts new episodes,
    as OmniSafe's rollout does."""
    num_envs: int = 1
    """Sub-envs stepped together (`make_env(num_envs=...)`)."""
    update_iters: int = 40
    """Passes over the epoch's data (off-policy: gradient steps per update cycle)."""
    minibatch_size: int = 64
    """Samples per gradient step (off-policy: the replay sample)."""
    target_kl: float = 0.02
    """PPO's early stop: the passes end once the mean KL to the collecting policy exceeds it."""
    clip_epsilon: float = 0.2
    """PPO's ratio clip."""
    gamma: float = 0.99
    """The discount of the reward and the cost (OmniSafe uses the same value for both)."""
    gae_lambda: float = 0.95
    """The GAE lambda of the reward and the cost."""
    actor_lr: float = 3e-4
    """The actor's Adam learning rate."""
    critic_lr: float = 3e-4
    """The critics' Adam learning rate."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """The hidden layers of the actor and the critics."""
    activation: str = "tanh"
    """The networks' activation: `tanh` or `relu`."""
    init_log_std: float = -0.5
    """The initial log standard deviation of the Gaussian policy."""
    max_grad_norm: float = 40.0
    """The gradient-norm clip, per network."""
    critic_l2_coeff: float = 0.001
    """The L2 penalty `coeff * sum(theta^2)` on both critics' parameters (OmniSafe's `use_critic_norm` /
    `critic_norm_coef`; 0 turns it off)."""
    entropy_coeff: float = 0.0
    """The entropy bonus."""
    normalize_obs: bool = True
    """Running observation normalization."""
    normalize_reward: bool = False
    """The learner's reward standardised by the running mean and std of the raw step rewards of all sub-envs,
    clipped to [-5, 5] (`RunningRewardNorm`; OmniSafe's `reward_normalize`). The logged episode reward stays raw."""
    normalize_cost: bool = False
    """The learner's cost standardised as `normalize_reward` does the reward (OmniSafe's `cost_normalize`). The
    logged episode cost, `J_C` and `cost_rate` stay raw."""
    cost_limit: float = 25.0
    """The limit d on the expected episode cost (the one value every part reads)."""
    episode_window: int = 100
    """Finished episodes averaged into J_C."""
    lambda_init: float = 0.001
    """The gradient multiplier's initial value."""
    lambda_lr: float = 0.035
    """The gradient multiplier's learning rate."""
    lambda_optimizer: str = "adam"
    """The gradient multiplier's optimizer: `adam` (OmniSafe) or `sgd`."""
    lambda_upper_bound: float | None = None
    """The gradient multiplier's upper bound; `None`: no bound."""
    pid_kp: float = 0.1
    """The PID controller's proportional gain."""
    pid_ki: float = 0.01
    """The PID controller's integral gain."""
    pid_kd: float = 0.01
    """The PID controller's derivative gain."""
    pid_delay: int = 10
    """The delay of the PID controller's one-sided derivative, in updates (epochs)."""
    pid_ema_alpha_p: float = 0.95
    """The PID controller's EMA factor a_p of the error."""
    pid_ema_alpha_d: float = 0.95
    """The PID controller's EMA factor a_d of the cost."""
    pid_integral_init: float = 0.001
    """The PID controller's initial integral I."""
    pid_penalty_max: float = 100.0
    """The PID controller's cap on the multiplier when neither normalization is on."""
    pid_sum_norm: bool = True
    """The PID objective is normalized by 1 + lam."""
    pid_diff_norm: bool = False
    """The PID objective is `(1 - lam) J_R - lam J_C`, I and lam clipped to [0, 1]; not with `pid_sum_norm`."""
    penalty_normalization: str = "sum"
    """How the mixed advantage is normalized: `sum` (divide by 1 + lam, OmniSafe), `none`, or `diff`;
    `ppo_pid` follows `pid_sum_norm`/`pid_diff_norm` instead."""
    cost_surrogate: str = "mixed"
    """`mixed` (the mixed advantage inside the clip) or `pessimistic` (rlpyt's clipped cost surrogate
    `max(r A_C, clip(r) A_C)`)."""
    checkpoint_every: int = 10
    """Epochs between checkpoints (the last epoch is always saved)."""
    logger: str = "csv"
    """`csv`, `tensorboard` or `wandb`."""
    eval_episodes: int = 0
    """Deterministic evaluation episodes at the end (0: none)."""
    threads: int = 1
    """Torch intra-op threads (1: one core per run, so that runs can share a machine); at most
    `MAX_THREADS` (256; far more threads than cores crash the simulator's start-up), and a run refuses
    more than the machine's CPUs (`check_threads_fit`)."""
    flush_denormal: bool = True
    """Torch's flush-denormal mode for the run (`torch.set_flush_denormal`): floats below 1.2e-38
    become 0. Without it the critics' vanishing gradients (a cost critic on a task whose cost is 0
    for long) turn denormal and slow every matrix product (docs/performance.md)."""
    compile: bool = False
    """`torch.compile` the loss module's gradient step instead of taking the fused step."""
    fused_update: bool = True
    """The PPO family's fused gradient step, and SAC's plain-tensor one, where each is the same math
    (`torchrl_safe.recipes.fused`; tested equal to the loss module's step)."""
    fast_rollout: bool = True
    """Collect with `EpochCollector` (the same data as TorchRL's `Collector`, without its per-step
    machinery) where it applies: `make_env`'s own transforms and the recipes' policy, on the CPU;
    other stacks (Sauté) take the `Collector`."""
    device: str = "cpu"
    """The torch device: `cpu`, `cuda`, `cuda:N`, `mps` or `xpu`."""
    max_episode_steps: int | None = None
    """An override of the task's time limit; `None`: the task's."""
    # -- penalty methods (IP3O, P3O) --
    penalty_eta: float = 20.0
    """The penalty weight of `ip3o` (IP3O's eta) and `p3o` (P3O's kappa); 20 in both releases."""
    celu_alpha: float = 5.0
    """The CELU scale alpha of `ip3o`, in raw episode-cost units; 5.0 = d / 5 for d = 25."""
    penalty_clip_ratio: bool = False
    """The P3O paper's clipped cost surrogate `max(r A_C, clip(r) A_C)` instead of the releases'
    `r A_C`."""
    penalty_horizon_factor: bool = False
    """The papers' `1 / (1 - gamma)` factor on the cost surrogate (off in the releases)."""
    penalty_cut_h: float | None = None
    """`ip3o`'s residual-gradient cut `max(CELU, -alpha (1 - h))`; `None`: no cut."""
    # -- trust-region methods (TRPO, TRPO-Lag, CPO) --
    trust_region_kl: float = 0.01
    """The KL radius delta of TRPO, TRPO-Lag and CPO (`trpo*`, `cpo`; OmniSafe 0.01): their line search
    accepts only a mean KL <= it. `target_kl` is PPO's early stop."""
    cg_iters: int = 15
    """Conjugate-gradient iterations (OmniSafe 15)."""
    cg_damping: float = 0.1
    """The Fisher damping of the conjugate gradient (OmniSafe 0.1)."""
    backtrack_ratio: float = 0.8
    """The line search's shrink factor (OmniSafe 0.8)."""
    backtrack_steps: int = 15
    """The line search's trials (OmniSafe 15)."""
    cpo_backtrack_steps: int = 20
    """CPO's line-search trials (OmniSafe's CPO: 20)."""
    fvp_subsample: int = 1
    """Fisher-vector products on every k-th sample (OmniSafe's `fvp_sample_freq`, 1)."""
    # -- Sauté and Simmer --
    saute_gamma: float = 0.999
    """Sauté's safety discount g in `(0, 1]` (`*_saute`, `*_simmer`; OmniSafe 0.999)."""
    unsafe_reward: float = -1.0
    """Sauté's reward once the budget is spent (OmniSafe -1.0)."""
    simmer_controller: str = "pi"
    """`pi` (the original: PI with anti-windup tracking a staircase) or `omnisafe` (OmniSafe's
    `SimmerPIDAgent`)."""
    simmer_initial_budget: float | None = None
    """The Simmer budget at the start; `None`: half of `cost_limit`."""
    simmer_levels: tuple[float, ...] | None = None
    """The `pi` staircase levels; `None`: 6 levels from the initial budget to `cost_limit`."""
    simmer_kp: float | None = None
    """The Simmer controller's proportional gain; `None`: the controller's default."""
    simmer_ki: float | None = None
    """The Simmer controller's integral gain; `None`: the controller's default."""
    simmer_kaw: float | None = None
    """The `pi` controller's anti-windup gain; `None`: the controller's default."""
    simmer_polyak: float = 0.995
    """The Simmer error filter's weight on its previous value, in [0, 1) (0.995: heavy filtering;
    not `target_tau`, a weight on the new value)."""
    simmer_max_step: float = 1.0
    """The bound on the Simmer budget's correction per epoch."""
    # -- off-policy (SAC, TD3, DDPG and their Lagrangian forms) --
    replay_size: int = 1_000_000
    """The replay buffer's capacity."""
    update_every: int = 1
    """Env steps between update cycles, all envs together (OmniSafe's `update_cycle`)."""
    start_learning_steps: int = 10_000
    """Uniform random actions, and no updates, before."""
    target_tau: float = 0.005
    """The target nets' soft-update weight on the new value, in (0, 1] (TorchRL's `SoftUpdate(tau=...)`)."""
    policy_delay: int = 2
    """Gradient steps per actor step and target update."""
    sac_alpha: float = 0.2
    """SAC's entropy weight (the initial one with `auto_alpha`)."""
    auto_alpha: bool = False
    """SAC tunes its entropy weight."""
    exploration_noise: float = 0.1
    """TD3's and DDPG's Gaussian action noise."""
    policy_noise: float = 0.2
    """TD3's target smoothing noise."""
    noise_clip: float = 0.5
    """TD3's clip of the target smoothing noise."""
    lambda_warmup_epochs: int = 0
    """Epochs before the multiplier moves."""
    save_buffer: bool = False
    """Checkpoints hold the replay buffer (exact resume)."""
    n_step: int = 1
    """n-step returns of the critics, within each collected batch (1: TD(0))."""
    # -- CVPO (FSRL's defaults) --
    cvpo_num_samples: int = 16
    """CVPO's K actions per state."""
    cvpo_estep_kl: float = 0.02
    """CVPO's E-step KL bound."""
    cvpo_estep_dual_max: float = 20.0
    """The clamp of CVPO's E-step duals (eta, lam)."""
    cvpo_estep_dual_lr: float = 0.02
    """The Adam learning rate of CVPO's E-step duals."""
    cvpo_mstep_kl_mu: float = 0.005
    """CVPO's M-step KL bound on the mean."""
    cvpo_mstep_kl_std: float = 0.0005
    """CVPO's M-step KL bound on the standard deviation."""
    cvpo_mstep_dual_max: float = 0.5
    """The clamp of CVPO's M-step duals."""
    cvpo_mstep_dual_lr: float = 0.1
    """The Adam learning rate of CVPO's M-step duals."""
    # -- OmniSafe's model settings (the omnisafe presets set them) --
    actor_lr_decay: str = "none"
    """The actor's learning-rate schedule (on-policy): `linear` falls linearly to 0 over the run, as
    OmniSafe's `linear_lr_decay` (a `LinearLR` stepped once per epoch); `none` keeps it constant. The
    `omnisafe` preset sets `linear` (docs: OmniSafe's settings)."""
    weight_init: str = "torch"
    """How the networks' weights are drawn (on-policy): `omnisafe` draws each layer as OmniSafe's
    `kaiming_uniform` initializer does (in its order), `torch` takes torch's own draws from the same
    distribution. The `omnisafe` preset sets `omnisafe`."""
    # -- FOCOPS, CUP, IPO, PCPO, CRPO (OmniSafe's defaults; each recipe checks its values when it builds) --
    focops_temperature: float = 1.5
    """FOCOPS's temperature lambda, > 0 (OmniSafe's `focops_lam`)."""
    focops_delta: float = 0.02
    """FOCOPS's per-sample KL threshold delta, > 0 (OmniSafe's `focops_eta`)."""
    focops_kl_mask: str = "per_sample"
    """FOCOPS's KL mask: `per_sample` (the paper: samples past delta drop out) or `omnisafe` (OmniSafe
    0.5.0's broadcast mask, which scales the whole surrogate by the unmasked fraction)."""
    ipo_kappa: float = 0.01
    """IPO's barrier weight 1/t, > 0 (OmniSafe's `kappa`)."""
    ipo_penalty_max: float = 1.0
    """IPO's largest penalty, > 0 (used at or beyond the limit; OmniSafe's `penalty_max`)."""
    pcpo_projection: str = "kl"
    """PCPO's projection metric: `kl` (the Fisher matrix, OmniSafe's) or `l2`."""
    pcpo_backtrack_steps: int = 200
    """PCPO's line-search trials (OmniSafe 200)."""
    crpo_tolerance: float = 2.0
    """CRPO's eta >= 0: an episode cost above d + eta makes the epoch's step a cost step (OmniSafe's
    `distance`)."""
    trust_region_kl_reduction: str = "sum"
    """How the trust-region methods (`trpo*`, `cpo`) reduce a sample's KL over the action's
    dimensions: `sum` is the KL of the whole action distribution, `mean` that over the action's
    dimension, as OmniSafe's TRPO family measures it (so with `trust_region_kl` 0.01, `sum` is
    dim(a) times tighter). It is the KL of the Fisher matrix, the step's length and the line
    search, and of the `policy_kl` metric (`kl` stays the summed KL). The `omnisafe_trpo` preset
    sets `mean` (docs: OmniSafe's settings)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            setattr(self, f.name, check_type(f.name, f.type, getattr(self, f.name)))
        check_values(self)

    @property
    def num_epochs(self) -> int:
        """`total_steps / steps_per_epoch`."""
        return self.total_steps // self.steps_per_epoch

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        """The inverse of `to_dict`; unknown keys are refused, naming them."""
        data = renamed_fields(data)
        unknown = set(data) - set(field_names())
        if unknown:
            raise ValueError(f"Unknown config fields {sorted(unknown)}.")
        return cls(**data)

    def save(self, path: str | Path, fast_paths: Mapping[str, str] | None = None) -> None:
        """Write the config as JSON; `fast_paths` (a run's `RunParts.paths`) goes under the key `fast_paths`."""
        data = self.to_dict()
        if fast_paths:
            data[FAST_PATHS_KEY] = dict(fast_paths)
        Path(path).write_text(json.dumps(data, indent=2))

    @classmethod
    def load(cls, path: str | Path) -> "TrainConfig":
        """The config of a `config.json` (written by `save`)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"{path} is not a readable config.json ({err}).") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path} does not hold a config object.")
        data.pop(FAST_PATHS_KEY, None)  # the run's record of its fast paths, not a field
        return cls.from_dict(data)


def field_names() -> list[str]:
    """The names of `TrainConfig`'s fields, in order."""
    return [f.name for f in dataclasses.fields(TrainConfig)]


def renamed_fields(values: Mapping[str, Any]) -> dict[str, Any]:
    """`values` with each old name of a renamed field (`RENAMED`) replaced by its new one, with a `FutureWarning`."""
    out, said = {}, []
    for key, value in values.items():
        new = RENAMED.get(key)
        if new is not None:
            if new in values:
                raise ValueError(f"{key} is the old name of {new}: give only {new}.")
            said.append(f"{key} is now {new}")
        out[new or key] = value
    if said:
        warnings.warn(f"config field{'s' if len(said) > 1 else ''} renamed: {', '.join(said)}; the old "
                      f"name{'s' if len(said) > 1 else ''} will go away.", FutureWarning, stacklevel=3)
    return out


def _accepting_old_names(init):
    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        init(self, *args, **renamed_fields(kwargs))
    return __init__


def _old_name(old: str, new: str) -> property:
    def get(self):
        warnings.warn(f"config field renamed: {old} is now {new}; the old name will go away.", FutureWarning,
                      stacklevel=2)
        return getattr(self, new)
    return property(get, doc=f"The old name of `{new}`.")


TrainConfig.__init__ = _accepting_old_names(TrainConfig.__init__)
for _old, _new in RENAMED.items():
    setattr(TrainConfig, _old, _old_name(_old, _new))


def _attribute_docstrings(cls: type) -> dict[str, str]:
    """`{field: the string literal right under it}` in the source of `cls`."""
    tree = ast.parse(Path(__file__).read_text(encoding="utf-8"))
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls.__name__).body
    return {node.target.id: inspect.cleandoc(after.value.value) for node, after in zip(body, body[1:])
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)}


_HELP = _attribute_docstrings(TrainConfig)


def field_help() -> dict[str, str]:
    """`{field: its help}`, in field order: the docstring under each field of `TrainConfig` (`""` if none)."""
    return {name: _HELP.get(name, "") for name in field_names()}
