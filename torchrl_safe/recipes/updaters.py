"""Policy updaters of the shared on-policy loop.

An updater takes one epoch of collected data, with reward and cost advantages
already written, and improves the policy and the critics. The PPO family uses
:class:`PPOUpdater`: minibatch passes over the data with the KL early stop of
OmniSafe. Trust-region methods bring their own updater with the same
``update(batch) -> metrics`` interface.

>>> # see torchrl_safe.recipes.on_policy for the loop that drives it
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from .models import _LOG_SQRT_2PI, gaussian_kl
from .packed_adam import PackedAdam
from .packed_mlp import PackedMLPs

__all__ = ["PPOUpdater"]


class PPOUpdater:
    """Minibatch passes of a PPO-family loss, with KL early stop and per-network gradient clipping.

    Each pass shuffles the epoch's samples into minibatches of
    ``minibatch_size``, steps the optimiser on the sum of the loss's ``loss_*``
    entries, and clips the gradient norm of each network in ``clip_groups``
    separately (OmniSafe clips the actor and each critic on its own). After each
    pass the mean ``KL(pi_old || pi)`` over the whole epoch is measured from the
    stored ``"loc"``/``"scale"``; the passes stop once it exceeds ``target_kl``.

    Args:
        loss: a PPO-family loss module (e.g. ``ClipPPOLagLoss``).
        policy_head: the module writing the policy's ``"loc"`` and ``"scale"``
            (the first module of the recipe's actor), for the KL measurement.
        optimizer: the optimiser over the loss's parameters.
        clip_groups: the parameter groups whose gradient norms are clipped separately.
        update_iters: passes over the data.
        minibatch_size: samples per gradient step.
        target_kl: the early-stop threshold (``None``: never stop early).
        max_grad_norm: the clip of each group's gradient norm.
        compile: run the loss module's forward and backward pass through
            ``torch.compile`` (after a compilation of 10-30 s per minibatch shape);
            it replaces the packed step.
        fused: take the packed step (:meth:`_packed_step`) where it computes
            exactly what the loss does (:meth:`can_fuse`: a plain
            :class:`~torchrl_safe.objectives.ClipPPOLagLoss` with a Gaussian head, no
            entropy bonus, no value clipping, ``functional=False``) and where the
            networks and the optimiser can be packed (MLPs of the same widths on the
            same observation, a default ``torch.optim.Adam``, one clip group per
            network): the actor and both critics run as one batched MLP
            (:class:`~torchrl_safe.recipes.packed_mlp.PackedMLPs`) and the clipped
            Adam step is taken on the packed buffer
            (:class:`~torchrl_safe.recipes.packed_adam.PackedAdam`). Tested equal to
            the loss module's forward, backward, ``clip_grad_norm_`` and
            ``Adam.step``; about 6x cheaper per gradient step on CPU
            (``benchmarks/train_throughput.py``). Its metrics are the loss terms and
            the clip fraction; the loss module's other diagnostics (ESS, ratio
            statistics, explained variances) come with ``fused=False``.
    """

    def __init__(
        self,
        loss: nn.Module,
        policy_head: nn.Module,
        optimizer: torch.optim.Optimizer,
        clip_groups: Sequence[Sequence[nn.Parameter]],
        update_iters: int,
        minibatch_size: int,
        target_kl: float | None,
        max_grad_norm: float,
        compile: bool = False,
        fused: bool = False,
    ):
        self.loss = loss
        self.policy_head = policy_head
        self.optimizer = optimizer
        self.clip_groups = [list(g) for g in clip_groups]
        self.update_iters = update_iters
        self.minibatch_size = minibatch_size
        self.target_kl = target_kl
        self.max_grad_norm = max_grad_norm
        packed = self._make_packed() if fused and not compile and self.can_fuse(loss, policy_head) else None
        self.fused = packed is not None
        self._packed, self._adam = packed if packed is not None else (None, None)
        if packed is not None:
            self._log_std, self._log_std_grad = self._packed.extra(0), self._packed.extra_grad(0)
        if compile:
            self._loss_and_backward = torch.compile(self._loss_and_backward)

    def _kl(self, flat: TensorDictBase) -> torch.Tensor:
        with torch.no_grad():
            new = self.policy_head(flat.select(*self.policy_head.in_keys))
            return gaussian_kl(flat["loc"], flat["scale"], new["loc"], new["scale"]).mean()

    @staticmethod
    def can_fuse(loss: nn.Module, policy_head: nn.Module) -> bool:
        """Whether the packed step (:meth:`_packed_step`) computes exactly what ``loss`` does."""
        from ..objectives import ClipPPOLagLoss
        from .models import GaussianHead

        obs_keys = [list(m.in_keys) for m in (policy_head, getattr(loss, "critic_network", None),
                                               getattr(loss, "cost_critic_network", None)) if m is not None]
        return (
            type(loss) is ClipPPOLagLoss
            and isinstance(getattr(policy_head, "module", None), GaussianHead)
            and len(obs_keys) == 3 and len(obs_keys[0]) == 1 and obs_keys[1] == obs_keys[2] == obs_keys[0]
            and not loss.entropy_bonus
            and loss.critic_coeff is not None
            and not loss.clip_value
            and not loss.functional
            and not loss.normalize_advantage
            and loss.cost_advantage_normalization == "none"
            and loss.reduction == "mean"
            and loss.loss_critic_type == "l2"
            and getattr(loss, "_asymmetric_clip", False) is False
        )

    def _make_packed(self) -> tuple[PackedMLPs, PackedAdam] | None:
        """Pack the actor's mean MLP (with its log std) and both critics, if the networks and optimiser allow it."""
        head = self.policy_head.module
        nets = [head.mean, self.loss.critic_network.module, self.loss.cost_critic_network.module]
        try:
            packed = PackedMLPs(nets, extras=[[head.log_std], [], []])
        except TypeError:
            return None
        if PackedAdam.unsupported(self.optimizer, packed) is not None:
            return None
        clip = {frozenset(map(id, g)) for g in self.clip_groups}
        if clip != {frozenset(map(id, packed.parameters(k))) for k in range(packed.members)}:
            return None  # the packed step clips per network: only when the clip groups are the networks
        return packed, PackedAdam(self.optimizer, packed, self.max_grad_norm)

    def _begin_packed_epoch(self, flat: TensorDictBase) -> torch.Tensor:
        """Take over the optimiser's state, read the loss's constants, and pack the columns the step reads.

        Returns the epoch's columns side by side in one ``[N, F]`` tensor: one
        gather per minibatch.
        """
        self._adam.sync()
        self._clip_bounds = tuple(float(b) for b in self.loss._clip_bounds)
        self._critic_coeffs = (float(self.loss.critic_coeff), float(self.loss.cost_critic_coeff))
        self._term_names = ["loss_objective", "loss_critic", "loss_cost_critic", "clip_fraction"]
        if self.loss.critic_l2_coeff:
            self._term_names.append("loss_critic_l2")
        keys = self.loss.tensor_keys
        names = [self.policy_head.in_keys[0], keys.action, keys.sample_log_prob, keys.advantage,
                 keys.cost_advantage, keys.value_target, keys.cost_value_target]
        columns = [flat.get(k).reshape(flat.numel(), -1) for k in names]
        self._columns, start = [], 0
        for c in columns:
            self._columns.append(slice(start, start + c.shape[-1]))
            start += c.shape[-1]
        return torch.cat(columns, -1)

    @torch.inference_mode()  # no autograd anywhere in the step: skip its bookkeeping (about 10% faster)
    def _packed_step(self, minibatch: torch.Tensor) -> torch.Tensor:
        """One gradient step on the packed networks; returns the values of ``self._term_names``
        (``loss_objective``, ``loss_critic``, ``loss_cost_critic``, ``clip_fraction``, ``loss_critic_l2``).

        Forward: the three networks as one batched MLP. The policy term and its
        gradient are the loss module's ``_policy_gain_and_grad``; the critic terms
        are the l2 loss (and the L2 parameter penalty). The backward pass (Gaussian
        log-density, then the networks) is written out: no autograd graph.
        """
        loss, packed = self.loss, self._packed
        obs, action, log_prob_old, adv, cost_adv, value_target, cost_value_target = (
            minibatch[:, c] for c in self._columns)
        out, cache = packed.forward(obs)
        act_dim, num_costs = packed.out_features[0], packed.out_features[2]
        loc = out[0, :, :act_dim]
        log_std = self._log_std
        inv_scale = (-log_std).exp()
        z = (action - loc) * inv_scale
        z2 = z * z
        log_prob = (-0.5 * z2 - log_std).sum(-1, keepdim=True) - act_dim * _LOG_SQRT_2PI
        log_weight = log_prob - log_prob_old
        clipped = log_weight.clamp(*self._clip_bounds)
        ratio, clipped_ratio = log_weight.exp(), clipped.exp()
        value_error = out[1, :, :1] - value_target
        cost_value_error = out[2, :, :num_costs] - cost_value_target
        gain, d_gain = loss._policy_gain_and_grad(ratio, clipped_ratio, adv, cost_adv)
        critic_coeff, cost_critic_coeff = self._critic_coeffs
        terms = [
            -gain.mean(),
            critic_coeff * value_error.square().mean(),
            cost_critic_coeff * cost_value_error.square().mean(),
            (clipped != log_weight).float().mean(),  # the clip fraction
        ]
        l2 = loss.critic_l2_coeff
        if l2:  # l2 * sum(theta^2) over the critics: their rows of the packed buffer (the padding is 0)
            terms.append(l2 * packed.data[1:].square().sum())
        # the chain rule, written out: loss terms -> log-density -> (loc, log std) and the values
        d_log_prob = d_gain.mul_(-1.0 / len(obs))
        grad_out = torch.zeros_like(out)
        grad_out[0, :, :act_dim] = d_log_prob * z * inv_scale  # d log N(a; loc, s) / d loc = z / s
        torch.mul(value_error, 2 * critic_coeff / value_error.numel(), out=grad_out[1, :, :1])
        torch.mul(cost_value_error, 2 * cost_critic_coeff / cost_value_error.numel(), out=grad_out[2, :, :num_costs])
        packed.backward(grad_out, cache)
        if l2:
            packed.grad[1:].add_(packed.data[1:], alpha=2 * l2)
        torch.sum(d_log_prob * (z2 - 1), 0, out=self._log_std_grad)  # d / d log s = z^2 - 1
        self._adam.step()
        return torch.stack(terms)

    def _loss_and_backward(self, minibatch: TensorDictBase) -> TensorDictBase:
        out = self.loss(minibatch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        total.backward()
        return out.detach()

    def _step(self, minibatch: TensorDictBase) -> TensorDictBase:
        self.optimizer.zero_grad(set_to_none=True)
        out = self._loss_and_backward(minibatch)
        for group in self.clip_groups:
            torch.nn.utils.clip_grad_norm_(group, self.max_grad_norm)
        self.optimizer.step()
        return out

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Run the passes on ``batch`` (any batch shape); return the epoch's update metrics."""
        keys = self.loss.tensor_keys
        needed = {*self.loss.in_keys, *self.policy_head.in_keys, "loc", "scale", keys.advantage,
                  keys.value_target, getattr(keys, "cost_advantage", None), getattr(keys, "cost_value_target", None)}
        # index only what the loss reads: minibatch indexing costs per key
        flat = batch.reshape(-1).select(*(k for k in needed if k is not None), strict=False)
        n = flat.numel()
        sums: dict[str, float] = {}
        steps = 0
        iters = 0
        kl = torch.zeros(())
        if self.fused:
            packed_data = self._begin_packed_epoch(flat)
            totals = torch.zeros(len(self._term_names), device=packed_data.device)
        for _ in range(self.update_iters):
            perm = torch.randperm(n)
            for idx in perm.split(self.minibatch_size):
                if self.fused:
                    totals += self._packed_step(packed_data.index_select(0, idx))
                else:
                    out = self._step(flat[idx])
                    for k, v in out.items():
                        if v.numel() == 1:
                            sums[k] = sums.get(k, 0.0) + float(v)
                steps += 1
            iters += 1
            kl = self._kl(flat)
            if self.target_kl is not None and kl > self.target_kl:
                break
        if self.fused:
            sums = dict(zip(self._term_names, totals.tolist()))
        metrics = {k: v / steps for k, v in sums.items()}
        metrics.update(kl=float(kl), update_iters_done=iters, gradient_steps=steps)
        return metrics
