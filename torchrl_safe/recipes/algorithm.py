"""What an algorithm contributes to the shared on-policy loop: the `Algorithm` spec and `EpochHook`.

The loop (`torchrl_safe.recipes.loop`) is shared. An `Algorithm` brings only what
its math changes, as functions that `torchrl_safe.recipes.build` calls once,
with the config, when it builds a run:

- `multiplier`: the controller that turns `J_C` into `lam` each epoch
  (`none` keeps it at 0, `lagrange`, `pid`);
- `make_loss(cfg, nets, num_costs)`: the loss module over the actor and the two critics;
- `make_updater(cfg, nets, loss, optimizer)`: how an epoch of data improves the
  policy, `update(batch, feedback) -> metrics`;
- `env_transforms(cfg, episode_length)`: transforms appended to the training env (Sauté);
- `make_hooks(cfg, env, loss)`: `EpochHook`s called each epoch with the batch and
  the epoch's `ConstraintFeedback`; they return metrics to log and may carry
  state (saved in checkpoints).

No part receives the run or reads the config after the build. This module
imports only the standard library.

>>> from torchrl_safe.recipes.algorithm import Algorithm
>>> from torchrl_safe.recipes.algorithms.ppo import make_lagrangian_loss, make_ppo_updater
>>> Algorithm("mine", "my method", make_lagrangian_loss, make_ppo_updater, multiplier="pid").multiplier
'pid'
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:  # pragma: no cover
    from .feedback import ConstraintFeedback

__all__ = ["Algorithm", "EpochHook", "MULTIPLIERS"]

MULTIPLIERS = ("none", "lagrange", "pid")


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
    """One algorithm of the on-policy loop (see the module docstring)."""

    name: str
    description: str
    make_loss: Callable[..., Any]
    make_updater: Callable[..., Any]
    multiplier: str = "none"
    env_transforms: Callable[..., list] = _no_transforms
    make_hooks: Callable[..., list] = _no_hooks
    tags: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if self.multiplier not in MULTIPLIERS:
            raise ValueError(f"multiplier must be one of {MULTIPLIERS}, got {self.multiplier!r}.")
