"""`PPOUpdater`: minibatch passes of a PPO-family loss with OmniSafe's KL early stop.

>>> from torchrl_safe.recipes.updaters import PPOUpdater  # built by torchrl_safe.recipes.build
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from ..models import gaussian_kl

__all__ = ["PPOUpdater", "update_metric_names"]


def update_metric_names(loss: nn.Module) -> list[str]:
    """The per-gradient-step metrics of the PPO family, the same on the loss-module and the fused path:
    the loss's `loss_*` terms (`loss_objective`, `loss_critic`, `loss_cost_critic`, and `loss_critic_l2`,
    `loss_entropy`, `loss_penalty` where the loss has them) and `clip_fraction`."""
    return [*(k for k in loss.out_keys if isinstance(k, str) and k.startswith("loss_")), "clip_fraction"]


class PPOUpdater:
    """Minibatch passes of a PPO-family loss, with KL early stop and per-network gradient clipping.

    Each pass shuffles the epoch's samples into minibatches of `minibatch_size`,
    steps the optimiser on the sum of the loss's `loss_*` entries, and clips the
    gradient norm of each network in `clip_groups` separately (OmniSafe clips the
    actor and each critic on its own). After each pass the mean `KL(pi_old || pi)`
    over the whole epoch is measured from the stored `"loc"`/`"scale"`; the passes
    stop once it exceeds `target_kl`.

    Args:
        loss: a PPO-family loss module (`ClipPPOLagLoss`, `CELUPenaltyLoss`).
        policy_head: the module writing the policy's `"loc"` and `"scale"`, for the KL.
        optimizer: the optimiser over the loss's parameters.
        clip_groups: the parameter groups whose gradient norms are clipped separately.
        update_iters: passes over the data.
        minibatch_size: samples per gradient step.
        target_kl: the early-stop threshold (`None`: never stop early).
        max_grad_norm: the clip of each group's gradient norm.
        apply_feedback: `feedback -> None`, called with the epoch's
            `ConstraintFeedback` before the passes (e.g. `loss.set_multiplier(feedback.multiplier)`).
        compile: run the loss's forward and backward through `torch.compile`.
    """

    def __init__(self, loss: nn.Module, policy_head: nn.Module, optimizer: torch.optim.Optimizer,
                 clip_groups: Sequence[Sequence[nn.Parameter]], *, update_iters: int, minibatch_size: int,
                 target_kl: float | None, max_grad_norm: float, apply_feedback: Callable[..., None],
                 compile: bool = False):
        self.loss = loss
        self.policy_head = policy_head
        self.optimizer = optimizer
        self.clip_groups = [list(g) for g in clip_groups]
        self.update_iters = update_iters
        self.minibatch_size = minibatch_size
        self.target_kl = target_kl
        self.max_grad_norm = max_grad_norm
        self.apply_feedback = apply_feedback
        self.metric_names = update_metric_names(loss)
        if compile:
            self._loss_and_backward = torch.compile(self._loss_and_backward)

    # -- the epoch ---------------------------------------------------------------------
    def update(self, batch: TensorDictBase, feedback) -> dict[str, float]:
        """Feed the loss the epoch's `feedback`, run the passes on `batch` (any batch shape); return the metrics."""
        self.apply_feedback(feedback)
        keys = self.loss.tensor_keys
        needed = {*self.loss.in_keys, *self.policy_head.in_keys, "loc", "scale", keys.advantage,
                  keys.value_target, keys.cost_advantage, keys.cost_value_target}
        # index only what the loss reads: minibatch indexing costs per key
        flat = batch.reshape(-1).select(*needed, strict=False)
        data = self.begin_epoch(flat)
        totals = None
        steps = iters = 0
        kl = torch.zeros(())
        for _ in range(self.update_iters):
            for idx in torch.randperm(flat.numel()).split(self.minibatch_size):
                values = self.step(data, idx)
                totals = values if totals is None else totals + values
                steps += 1
            iters += 1
            kl = self._kl(flat)
            if self.target_kl is not None and kl > self.target_kl:
                break
        metrics = dict(zip(self.metric_names, (totals / steps).tolist()))
        metrics.update(kl=float(kl), update_iters_done=iters, gradient_steps=steps)
        return metrics

    def begin_epoch(self, flat: TensorDictBase):
        """What `step` indexes each minibatch from (here the flat TensorDict)."""
        return flat

    def step(self, data: TensorDictBase, idx: torch.Tensor) -> torch.Tensor:
        """One gradient step on `data[idx]`; returns the values of `metric_names`."""
        self.optimizer.zero_grad(set_to_none=True)
        out = self._loss_and_backward(data[idx])
        for group in self.clip_groups:
            torch.nn.utils.clip_grad_norm_(group, self.max_grad_norm)
        self.optimizer.step()
        return torch.stack([out.get(name).reshape(()) for name in self.metric_names])

    def _loss_and_backward(self, minibatch: TensorDictBase) -> TensorDictBase:
        out = self.loss(minibatch)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        return out.detach()

    def _kl(self, flat: TensorDictBase) -> torch.Tensor:
        with torch.no_grad():
            new = self.policy_head(flat.select(*self.policy_head.in_keys))
            return gaussian_kl(flat["loc"], flat["scale"], new["loc"], new["scale"]).mean()
