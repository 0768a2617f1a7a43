"""What an algorithm declares: its loop family (`OnPolicyAlgorithm`, `OffPolicyAlgorithm`) and its parts.

An algorithm is one of two types; the type is the loop family and carries
everything that differs between the loops: the build step (`build(cfg) ->
RunParts`), the run class (`OnPolicyRun`, `OffPolicyRun`), the default preset, the
per-epoch line and the config fields the family reads. Nothing dispatches on a tag.

An algorithm brings only what its math changes, as functions that the build calls
once, with the config:

- `multiplier`: the controller that turns `J_C` into `lam` each epoch
  (`none` keeps it at 0, `lagrange`, `pid`);
- `make_loss`: the loss module. On-policy: `make_loss(cfg, nets, num_constraints)` over the
  actor and the two critics; off-policy: `make_loss(cfg, nets, num_constraints, episode_length)`
  over the actor and the two Q-networks;
- `make_updater(cfg, nets, loss, optimizer)`: how data improves the policy. On-policy:
  `update(batch, feedback) -> metrics` once an epoch; off-policy: `update(sample,
  iters) -> metrics` once an update cycle;
- `reads`: the config fields its own parts read (those of the family, the run and
  the multiplier are added by `fields()`); a field the user sets explicitly that the
  algorithm does not read is refused by `check_reads`, naming the algorithm;
- `env_transforms(cfg, episode_length)`: transforms appended to the training env (Sauté);
- on-policy only: `make_hooks(cfg, env, loss)`, `EpochHook`s called each
  epoch with the batch and the epoch's `ConstraintFeedback` (they return metrics to
  log and may carry state, saved in checkpoints). The off-policy type has neither: an
  off-policy algorithm cannot declare a hook that its loop would not call;
- off-policy only: `actor` (`tanh_normal`: SAC; `gaussian`: CVPO; `deterministic`:
  TD3, DDPG) and `fixed_horizon` (a per-step cost limit that needs the episode length).

No part receives the run or reads the config after the build. This module
imports only the standard library.

>>> from torchrl_safe.recipes.algorithm import OnPolicyAlgorithm
>>> from torchrl_safe.recipes.algorithms.ppo import make_lagrangian_loss, make_ppo_updater
>>> mine = OnPolicyAlgorithm("mine", "my method", make_lagrangian_loss, make_ppo_updater, multiplier="pid")
>>> mine.multiplier, mine.preset, "pid_kp" in mine.fields(), "replay_size" in mine.fields()
('pid', 'omnisafe', True, False)
>>> check_reads(mine, {"cvpo_num_samples": 8})  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: mine (on-policy) does not read cvpo_num_samples: remove it (the fields mine reads: ...).
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Iterable

if TYPE_CHECKING:  # pragma: no cover
    from .feedback import ConstraintFeedback

__all__ = ["Algorithm", "OnPolicyAlgorithm", "OffPolicyAlgorithm", "EpochHook", "MULTIPLIERS", "MULTIPLIER_ARGS",
           "ACTORS", "check_reads"]

MULTIPLIERS = ("none", "lagrange", "pid")
ACTORS = ("tanh_normal", "gaussian", "deterministic")

#: The fields every run reads (the run directory, the env, the networks' sizes, the episode window, ...).
RUN_FIELDS = ("algo", "env", "seed", "total_steps", "steps_per_epoch", "num_envs", "gamma", "actor_lr", "critic_lr",
              "hidden_sizes", "activation", "normalize_obs", "normalize_reward", "normalize_cost", "cost_limit",
              "episode_window", "checkpoint_every", "logger", "eval_episodes", "threads", "flush_denormal", "device",
              "max_episode_steps")

#: The config fields of each multiplier controller: `(prefix, arguments)`, the field of an argument being
#: `prefix + argument` (`lambda_upper_bound` is `LagrangeMultiplier(upper_bound=...)`).
MULTIPLIER_ARGS = {
    "none": ("", ()),
    "lagrange": ("lambda_", ("init", "lr", "optimizer", "upper_bound")),
    "pid": ("pid_", ("kp", "ki", "kd", "delay", "ema_alpha_p", "ema_alpha_d", "integral_init", "penalty_max",
                     "sum_norm", "diff_norm")),
}

#: The fields each multiplier controller reads.
MULTIPLIER_FIELDS = {m: tuple(prefix + arg for arg in args) for m, (prefix, args) in MULTIPLIER_ARGS.items()}


class EpochHook:
    """A per-epoch hook of an algorithm: `before_update` and `after_update` return metrics.

    Both receive the epoch's batch (advantages written for `after_update`) and its
    `ConstraintFeedback`. A hook with state gives it through `state_dict` /
    `load_state_dict` (plain tensors and values), checkpointed under `name`.
    """

    name = "hook"

    def before_update(self, batch, feedback: "ConstraintFeedback") -> dict[str, float]:
        return {}

    def after_update(self, batch, feedback: "ConstraintFeedback") -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def _no_transforms(cfg, episode_length: int) -> list:
    return []


def _no_hooks(cfg, env, loss) -> list:
    return []


@dataclass(frozen=True)
class Algorithm:
    """What both loop families declare (see the module docstring); declare an `OnPolicyAlgorithm` or an
    `OffPolicyAlgorithm`. `Algorithm(...)` itself still makes an `OnPolicyAlgorithm`, with a `DeprecationWarning`."""

    #: `on-policy` or `off-policy`, for messages.
    family: ClassVar[str] = ""
    #: The fields the family's loop and build read, beyond `RUN_FIELDS`.
    family_fields: ClassVar[tuple[str, ...]] = ()
    #: `module:name` of the family's build function and run class (imported on use: this module stays
    #: free of torch, and of import cycles).
    builder: ClassVar[str] = ""
    runner: ClassVar[str] = ""

    name: str
    description: str
    make_loss: Callable[..., Any]
    make_updater: Callable[..., Any]
    multiplier: str = "none"
    env_transforms: Callable[..., list] = _no_transforms
    tags: tuple[str, ...] = field(default_factory=tuple)
    reads: tuple[str, ...] = field(default_factory=tuple)
    preset: str = "omnisafe"

    def __new__(cls, *args, **kwargs):
        if cls is Algorithm:
            warnings.warn("Algorithm(...) is the on-policy type: declare an OnPolicyAlgorithm (or an "
                          "OffPolicyAlgorithm).", DeprecationWarning, stacklevel=2)
            cls = OnPolicyAlgorithm
        return super().__new__(cls)

    def __post_init__(self):
        if self.multiplier not in MULTIPLIERS:
            raise ValueError(f"multiplier must be one of {MULTIPLIERS}, got {self.multiplier!r}.")

    def fields(self) -> frozenset[str]:
        """The config fields a run of this algorithm reads: the run's, the family's, the multiplier's and `reads`."""
        return frozenset((*RUN_FIELDS, *self.family_fields, *MULTIPLIER_FIELDS[self.multiplier], *self.reads))

    def build(self, cfg):
        """The parts of a run of this algorithm (`RunParts`), from `cfg` (imports torch)."""
        return _resolve(self.builder)(cfg, self)

    def run_class(self):
        """The loop that trains this algorithm (imports torch)."""
        return _resolve(self.runner)

    def epoch_line(self, metrics: dict[str, Any], num_epochs: int) -> str:
        """The line printed per epoch."""
        raise NotImplementedError


def _resolve(path: str):
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _episodes(metrics: dict[str, Any]) -> str:
    if "episode_reward" in metrics:
        return f"reward {metrics['episode_reward']:.2f} cost {metrics['episode_cost']:.2f}"
    return "no episode finished"


@dataclass(frozen=True)
class OnPolicyAlgorithm(Algorithm):
    """An algorithm of the on-policy loop (`OnPolicyRun`; parts from `torchrl_safe.recipes.build`)."""

    family: ClassVar[str] = "on-policy"
    family_fields: ClassVar[tuple[str, ...]] = ("gae_lambda", "init_log_std", "fast_rollout", "actor_lr_decay",
                                                "weight_init")
    builder: ClassVar[str] = "torchrl_safe.recipes.build:build_on_policy"
    runner: ClassVar[str] = "torchrl_safe.recipes.loop:OnPolicyRun"

    make_hooks: Callable[..., list] = _no_hooks

    def epoch_line(self, metrics: dict[str, Any], num_epochs: int) -> str:
        """Reward, cost (or "no episode finished"), multiplier, KL, speed."""
        return (f"epoch {metrics['epoch']}/{num_epochs} steps {metrics['env_steps']} {_episodes(metrics)} "
                f"lam {metrics['lagrange_multiplier']:.4f} kl {metrics['kl']:.4f} "
                f"steps/s {metrics['env_steps_per_s']:.0f}")


@dataclass(frozen=True)
class OffPolicyAlgorithm(Algorithm):
    """An algorithm of the off-policy loop (`OffPolicyRun`; parts from `torchrl_safe.recipes.off_policy`)."""

    family: ClassVar[str] = "off-policy"
    family_fields: ClassVar[tuple[str, ...]] = ("replay_size", "update_every", "update_iters", "minibatch_size",
                                                "start_learning_steps", "exploration_noise", "lambda_warmup_epochs",
                                                "save_buffer", "n_step")
    builder: ClassVar[str] = "torchrl_safe.recipes.off_policy:build_off_policy"
    runner: ClassVar[str] = "torchrl_safe.recipes.off_policy:OffPolicyRun"

    preset: str = "omnisafe_offpolicy"
    actor: str = "deterministic"
    fixed_horizon: bool = False

    def __post_init__(self):
        super().__post_init__()
        if self.actor not in ACTORS:
            raise ValueError(f"actor must be one of {ACTORS}, got {self.actor!r}.")

    def epoch_line(self, metrics: dict[str, Any], num_epochs: int) -> str:
        """Reward, cost (or "no episode finished"), multiplier, gradient steps, speed."""
        return (f"epoch {metrics['epoch']}/{num_epochs} steps {metrics['env_steps']} {_episodes(metrics)} "
                f"lam {metrics['lagrange_multiplier']:.4f} grad steps {metrics['gradient_steps']} "
                f"steps/s {metrics['env_steps_per_s']:.0f}")


def check_reads(algorithm: Algorithm, given: Iterable[str]) -> None:
    """Refuse the fields in `given` (those the user set explicitly) that no part of `algorithm` reads."""
    reads = algorithm.fields()
    unread = sorted(set(given) - reads)
    if unread:
        raise ValueError(f"{algorithm.name} ({algorithm.family}) does not read {', '.join(unread)}: remove "
                         f"{'them' if len(unread) > 1 else 'it'} (the fields {algorithm.name} reads: "
                         f"{', '.join(sorted(reads))}).")
