"""The algorithms of the on-policy loop, and what each contributes to it.

The loop of :class:`~torchrl_safe.recipes.OnPolicyRun` is shared. An
:class:`Algorithm` brings only what its math changes:

- ``multiplier``: which controller writes the loss's Lagrange multiplier once
  per epoch (``none`` keeps it at 0, ``lagrange``, ``pid``);
- ``make_loss``: the loss module over the actor and the two critics;
- ``make_updater``: how an epoch of data improves the policy (minibatch passes
  for the PPO family, a natural-gradient step for trust-region methods);
- ``env_transforms``: transforms appended to the training env (e.g. Sauté);
- ``before_update`` / ``after_update``: per-epoch hooks receiving the run and
  the mean episode cost ``J_C`` (e.g. handing ``J_C`` to a penalty loss, or a
  Simmer budget update); they return extra metrics to log. The epoch's data is
  ``run.batch``;
- ``make_extra_state``: ``run -> {name: object}``, called once the run is built
  (before a resume loads its checkpoint): objects with ``state_dict`` /
  ``load_state_dict`` (e.g. a Simmer controller) that the run keeps in
  ``run.extra_state`` and checkpoints.

Register a new one with :func:`register_algorithm`.

Examples:
    >>> from torchrl_safe.recipes.algorithms import ALGORITHMS
    >>> {"ppo", "ppo_lag", "ppo_pid"} <= set(ALGORITHMS)  # and those of the extension modules
    True
    >>> ALGORITHMS["ppo_pid"].multiplier
    'pid'
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import torch

if TYPE_CHECKING:  # pragma: no cover
    from .config import TrainConfig
    from .on_policy import OnPolicyRun

__all__ = ["Algorithm", "ALGORITHMS", "register_algorithm", "make_ppo_lag_loss", "make_ppo_updater",
           "recipe_loss_kwargs"]


def recipe_loss_kwargs(cfg: "TrainConfig") -> dict[str, Any]:
    """The settings every loss of the loop shares (OmniSafe's: l2 critic loss with its L2 parameter
    penalty, no entropy by default).

    Advantages are normalised once per epoch over the whole batch by the loop
    (OmniSafe), so the loss's own per-minibatch normalisations are off. The
    networks are called as modules (``functional=False``): the loop has no target
    networks, and it saves the parameter swapping of the functional call (about
    0.4 ms per gradient step on CPU).
    """
    return dict(
        clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coef, entropy_bonus=cfg.entropy_coef > 0,
        loss_critic_type="l2", normalize_advantage=False, cost_advantage_normalization="none",
        functional=False, critic_l2_coeff=cfg.critic_l2_coef,
    )


def make_ppo_lag_loss(cfg: "TrainConfig", actor, critic, cost_critic, num_costs: int):
    """``ClipPPOLagLoss`` with the loop's shared settings (:func:`recipe_loss_kwargs`)."""
    from ..objectives import ClipPPOLagLoss

    return ClipPPOLagLoss(
        actor, critic, cost_critic, num_constraints=num_costs, penalty_normalization=cfg.penalty_mode,
        cost_surrogate=cfg.cost_surrogate, **recipe_loss_kwargs(cfg),
    )


def make_ppo_updater(run: "OnPolicyRun"):
    """Minibatch passes with KL early stop (:class:`~torchrl_safe.recipes.updaters.PPOUpdater`)."""
    from .updaters import PPOUpdater

    cfg = run.cfg
    return PPOUpdater(
        run.loss, run.policy_head, run.optimizer,
        clip_groups=[list(run.actor.parameters()), list(run.critic.parameters()),
                     list(run.cost_critic.parameters())],
        update_iters=cfg.update_iters, minibatch_size=cfg.minibatch_size,
        target_kl=cfg.target_kl, max_grad_norm=cfg.max_grad_norm, compile=cfg.compile,
        fused=cfg.fused_update,
    )


def _no_transforms(cfg: "TrainConfig") -> list:
    return []


@dataclass(frozen=True)
class Algorithm:
    """What one algorithm contributes to the shared on-policy loop (see the module docstring)."""

    name: str
    description: str
    multiplier: str = "none"
    make_loss: Callable[..., Any] = make_ppo_lag_loss
    make_updater: Callable[["OnPolicyRun"], Any] = make_ppo_updater
    env_transforms: Callable[["TrainConfig"], list] = _no_transforms
    before_update: Callable[["OnPolicyRun", torch.Tensor], dict] | None = None
    after_update: Callable[["OnPolicyRun", torch.Tensor], dict] | None = None
    make_extra_state: Callable[["OnPolicyRun"], dict] | None = None
    tags: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if self.multiplier not in ("none", "lagrange", "pid"):
            raise ValueError(f"multiplier must be none, lagrange or pid, got {self.multiplier!r}.")


ALGORITHMS: dict[str, Algorithm] = {}


def register_algorithm(algorithm: Algorithm) -> Algorithm:
    """Make ``algorithm`` available as ``TrainConfig(algo=name)`` and ``torchrl-safe train --algo name``."""
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


register_algorithm(Algorithm("ppo", "PPO, unconstrained (the multiplier stays 0; the cost critic still learns)"))
register_algorithm(Algorithm("ppo_lag", "PPO-Lagrangian: gradient multiplier (Ray et al. 2019)", "lagrange"))
register_algorithm(Algorithm("ppo_pid", "PPO with the PID Lagrangian (Stooke et al. 2020)", "pid"))


def _load_extensions() -> None:
    """Import the modules that register more algorithms (penalty, trust-region, Sauté families)."""
    import importlib

    for module in ("torchrl_safe.recipes.penalty_algorithms", "torchrl_safe.recipes.trust_region_algorithms",
                   "torchrl_safe.recipes.saute_algorithms"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise


_load_extensions()
