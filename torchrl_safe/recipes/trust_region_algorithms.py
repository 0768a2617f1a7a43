"""The trust-region family in the shared on-policy loop: ``trpo``, ``trpo_lag``, ``trpo_pid`` and ``cpo``.

Each epoch the actor takes ONE natural-gradient step on the whole batch
(:class:`~torchrl_safe.objectives.NaturalGradientStep` or
:class:`~torchrl_safe.objectives.CPOStep`), then the reward and cost critics
take ``update_iters`` passes of minibatch gradient steps on the critic losses of
:class:`~torchrl_safe.objectives.ClipPPOLagLoss` (OmniSafe's order, and its
``omnisafe_trpo`` preset: 10 passes of 128 at lr 1e-3). The loss module is the
PPO family's (critics, reward and cost GAE, the multiplier buffer); only the
updater differs:

- ``trpo``: TRPO (Schulman et al. 2015) on the reward advantage;
- ``trpo_lag`` / ``trpo_pid``: TRPO on the loss's mixed advantage
  ``(A_R - lam A_C) / (1 + lam)`` with the gradient / PID multiplier, the
  same controllers as ``ppo_lag`` / ``ppo_pid``;
- ``cpo``: CPO (Achiam et al. 2017) with ``c = J_C - d`` handed over by the
  ``before_update`` hook; the case taken is logged per epoch as ``cpo_case``
  (see :data:`~torchrl_safe.objectives.CPO_CASES`).

Examples:
    >>> from torchrl_safe.recipes.algorithms import ALGORITHMS
    >>> [ALGORITHMS[a].multiplier for a in ("trpo", "trpo_lag", "trpo_pid", "cpo")]
    ['none', 'lagrange', 'pid', 'none']
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from ..objectives import CPOStep, NaturalGradientStep
from .algorithms import Algorithm, register_algorithm
from .models import gaussian_kl

if TYPE_CHECKING:  # pragma: no cover
    from .on_policy import OnPolicyRun

__all__ = ["TrustRegionUpdater", "CPOUpdater", "make_trpo_updater", "make_cpo_updater"]


class TrustRegionUpdater:
    """One natural-gradient step of the actor, then minibatch passes of the critics (TRPO, TRPO-Lag).

    The actor's step uses the loss's mixed advantage ``loss.mixed_advantage(A_R, A_C)``
    (the reward advantage when the multiplier is 0). The critics minimise the
    loss's ``loss_critic`` and ``loss_cost_critic`` on their value targets, with
    the optimiser's steps (only parameters with a gradient move, so an optimiser
    that also holds the actor leaves it alone) and each network's gradient norm
    clipped separately.

    Args:
        loss: a :class:`~torchrl_safe.objectives.ClipPPOLagLoss` (critics, keys, multiplier).
        policy_step: the actor's step (:class:`~torchrl_safe.objectives.NaturalGradientStep`).
        optimizer: an optimiser over the critics' parameters (it may hold the actor's too).
        clip_groups: the parameter groups whose gradient norms are clipped separately.
        update_iters: the critics' passes over the data.
        minibatch_size: samples per critic step.
        max_grad_norm: the clip of each group's gradient norm.
        policy_head: the module writing ``"loc"``/``"scale"``, for the ``kl`` metric
            (mean ``KL(pi_old || pi)`` from the batch's stored ``"loc"``/``"scale"``).
    """

    def __init__(
        self,
        loss: nn.Module,
        policy_step: NaturalGradientStep,
        optimizer: torch.optim.Optimizer,
        clip_groups: Sequence[Sequence[nn.Parameter]],
        update_iters: int,
        minibatch_size: int,
        max_grad_norm: float,
        policy_head: nn.Module | None = None,
    ):
        self.loss = loss
        self.policy_step = policy_step
        self.optimizer = optimizer
        self.clip_groups = [list(g) for g in clip_groups]
        self.update_iters = update_iters
        self.minibatch_size = minibatch_size
        self.max_grad_norm = max_grad_norm
        self.policy_head = policy_head

    def _advantages(self, flat: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        keys = self.loss.tensor_keys
        return flat.get(keys.advantage), flat.get(keys.cost_advantage)

    def policy_update(self, flat: TensorDictBase) -> dict[str, float]:
        """The actor's step on the flat batch; returns its metrics."""
        reward_adv, cost_adv = self._advantages(flat)
        return self.policy_step.step(flat, self.loss.mixed_advantage(reward_adv, cost_adv))

    def critic_update(self, flat: TensorDictBase) -> dict[str, float]:
        """``update_iters`` shuffled passes of critic steps; returns the mean critic losses."""
        keys = self.loss.tensor_keys
        needed = [*self.loss.critic_network.in_keys, *self.loss.cost_critic_network.in_keys,
                  keys.value_target, keys.cost_value_target]
        if self.loss.clip_value:
            needed += [keys.value, keys.cost_value]
        flat = flat.select(*dict.fromkeys(needed))  # index only what the critic losses read
        n = flat.numel()
        sums = {"loss_critic": 0.0, "loss_cost_critic": 0.0}
        if self.loss.critic_l2_coeff:
            sums["loss_critic_l2"] = 0.0
        steps = 0
        for _ in range(self.update_iters):
            for idx in torch.randperm(n).split(self.minibatch_size):
                mb = flat[idx]
                loss_critic = self.loss.loss_critic(mb)[0].mean()
                loss_cost_critic = self.loss.loss_cost_critic(mb)[0].mean()
                total = loss_critic + loss_cost_critic
                if self.loss.critic_l2_coeff:  # OmniSafe's critic_norm_coef
                    loss_l2 = self.loss.critic_l2_penalty()
                    total = total + loss_l2
                    sums["loss_critic_l2"] += float(loss_l2.detach())
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                for group in self.clip_groups:
                    torch.nn.utils.clip_grad_norm_(group, self.max_grad_norm)
                self.optimizer.step()
                sums["loss_critic"] += float(loss_critic.detach())
                sums["loss_cost_critic"] += float(loss_cost_critic.detach())
                steps += 1
        out = {k: v / max(steps, 1) for k, v in sums.items()}
        out["gradient_steps"] = steps
        return out

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """The epoch's update on ``batch`` (any batch shape): the actor's step, then the critics."""
        flat = batch.reshape(-1)
        metrics = self.policy_update(flat)
        metrics["policy_kl"] = metrics.pop("kl")
        metrics.update(self.critic_update(flat))
        metrics["kl"] = self._measured_kl(flat, metrics["policy_kl"])
        metrics["update_iters_done"] = self.update_iters
        return metrics

    def _measured_kl(self, flat: TensorDictBase, fallback: float) -> float:
        if self.policy_head is None or "loc" not in flat.keys() or "scale" not in flat.keys():
            return fallback
        with torch.no_grad():
            new = self.policy_head(flat.select(*self.policy_head.in_keys))
            return float(gaussian_kl(flat["loc"], flat["scale"], new["loc"], new["scale"]).mean())


class CPOUpdater(TrustRegionUpdater):
    """:class:`TrustRegionUpdater` with a CPO step of the actor (single constraint).

    ``constraint_violation`` (``c = J_C - d``) must be set before each
    :meth:`update` (the ``cpo`` algorithm's ``before_update`` hook does it).
    The actor's step reads the reward and the cost advantages separately.
    """

    constraint_violation: float | None = None

    def policy_update(self, flat: TensorDictBase) -> dict[str, float]:
        if self.constraint_violation is None:
            raise RuntimeError("CPOUpdater: set constraint_violation (J_C - d) before update().")
        reward_adv, cost_adv = self._advantages(flat)
        if cost_adv.shape[-1] != 1:
            raise ValueError(f"CPO handles one constraint; the cost advantage has {cost_adv.shape[-1]}.")
        return self.policy_step.step(flat, reward_adv, cost_adv, self.constraint_violation)


def _updater_args(run: "OnPolicyRun") -> dict:
    cfg = run.cfg
    return dict(
        optimizer=run.optimizer,
        clip_groups=[list(run.critic.parameters()), list(run.cost_critic.parameters())],
        update_iters=cfg.update_iters, minibatch_size=cfg.minibatch_size, max_grad_norm=cfg.max_grad_norm,
        policy_head=run.policy_head,
    )


def _step_args(cfg) -> dict:
    return dict(target_kl=cfg.trust_region_kl, cg_iters=cfg.cg_iters, cg_damping=cfg.cg_damping,
                backtrack_ratio=cfg.backtrack_ratio, fvp_subsample=cfg.fvp_subsample)


def make_trpo_updater(run: "OnPolicyRun") -> TrustRegionUpdater:
    """The TRPO updater of a run (``trpo``, ``trpo_lag``, ``trpo_pid``), from its config."""
    cfg = run.cfg
    step = NaturalGradientStep(run.policy_head, backtrack_steps=cfg.backtrack_steps, **_step_args(cfg))
    return TrustRegionUpdater(run.loss, step, **_updater_args(run))


def make_cpo_updater(run: "OnPolicyRun") -> CPOUpdater:
    """The CPO updater of a run, from its config."""
    if run.num_costs != 1:
        raise ValueError(f"cpo handles a single constraint; the task has {run.num_costs} costs.")
    cfg = run.cfg
    step = CPOStep(run.policy_head, backtrack_steps=cfg.cpo_backtrack_steps, **_step_args(cfg))
    return CPOUpdater(run.loss, step, **_updater_args(run))


def _cpo_before_update(run: "OnPolicyRun", episode_cost: torch.Tensor) -> dict[str, float]:
    """Hands ``c = J_C - d`` (raw episode units) to the CPO updater."""
    c = float(torch.as_tensor(episode_cost).reshape(-1)[0]) - run.cfg.cost_limit
    run.updater.constraint_violation = c
    return {}


register_algorithm(Algorithm(
    "trpo", "TRPO, unconstrained (Schulman et al. 2015); the cost critic still learns",
    make_updater=make_trpo_updater, tags=("trust_region",),
))
register_algorithm(Algorithm(
    "trpo_lag", "TRPO-Lagrangian: TRPO on the mixed advantage, gradient multiplier", "lagrange",
    make_updater=make_trpo_updater, tags=("trust_region",),
))
register_algorithm(Algorithm(
    "trpo_pid", "TRPO with the PID Lagrangian (Stooke et al. 2020)", "pid",
    make_updater=make_trpo_updater, tags=("trust_region",),
))
register_algorithm(Algorithm(
    "cpo", "Constrained Policy Optimization (Achiam et al. 2017); the case is logged as cpo_case",
    make_updater=make_cpo_updater, before_update=_cpo_before_update, tags=("trust_region",),
))
